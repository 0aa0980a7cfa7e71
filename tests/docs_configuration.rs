//! docs/configuration.md against the schema: every TOML example of the page parses with the real
//! parser (so every key it shows exists and validates), the examples together show every key of
//! the schema, and the page's key tables list exactly the schema's keys, table by table.
//!
//! The independent figure: the schema's key set is read from the `Deserialize` implementation of
//! [`RawConfig`] itself (a tracing deserializer that walks every struct the derive describes,
//! `#[serde(rename)]` included), not from a list kept beside it; the page's keys are read from its
//! text. A key added to `src/config/raw.rs` and not documented, or documented and not in the
//! schema, fails here.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use fracaxis::config::{AxesConfig, Config, RawConfig, AXIS_TABLES};
use serde::de::value::{BorrowedStrDeserializer, Error as DeError};
use serde::de::{self, DeserializeSeed, Deserializer, MapAccess, SeqAccess, Visitor};

const SPANNED: &str = "$__serde_spanned_private_Spanned";

/// A deserializer that visits every field of every struct once, recording the dotted path of each
/// leaf (a value that is not a struct): `drive.sdo.index`, `rotor.load.stiffness`, `name`.
struct Tracer<'a> {
    path: String,
    leaves: &'a mut BTreeSet<String>,
}

impl<'a> Tracer<'a> {
    fn leaf(self) {
        self.leaves.insert(self.path);
    }
    fn child(&mut self, field: &str) -> Tracer<'_> {
        let path = if self.path.is_empty() {
            field.to_string()
        } else {
            format!("{}.{field}", self.path)
        };
        Tracer {
            path,
            leaves: self.leaves,
        }
    }
}

/// The fields of one struct, each given as key and then as a traced value.
struct Fields<'a, 'b> {
    tracer: &'b mut Tracer<'a>,
    fields: &'static [&'static str],
    next: usize,
    /// Spanned's wrapper: its value is the field itself, at the same path.
    spanned: bool,
}

impl<'de> MapAccess<'de> for Fields<'_, '_> {
    type Error = DeError;
    fn next_key_seed<K: DeserializeSeed<'de>>(
        &mut self,
        seed: K,
    ) -> Result<Option<K::Value>, DeError> {
        match self.fields.get(self.next) {
            Some(f) => seed.deserialize(BorrowedStrDeserializer::new(f)).map(Some),
            None => Ok(None),
        }
    }
    fn next_value_seed<V: DeserializeSeed<'de>>(&mut self, seed: V) -> Result<V::Value, DeError> {
        let field = self.fields[self.next];
        self.next += 1;
        if self.spanned {
            if field.ends_with("_value") {
                let t = Tracer {
                    path: self.tracer.path.clone(),
                    leaves: self.tracer.leaves,
                };
                seed.deserialize(t)
            } else {
                seed.deserialize(serde::de::value::U64Deserializer::<DeError>::new(0))
            }
        } else {
            seed.deserialize(self.tracer.child(field))
        }
    }
}

/// One element of an array of tables.
struct One<'a, 'b> {
    tracer: Option<&'b mut Tracer<'a>>,
}

impl<'de> SeqAccess<'de> for One<'_, '_> {
    type Error = DeError;
    fn next_element_seed<T: DeserializeSeed<'de>>(
        &mut self,
        seed: T,
    ) -> Result<Option<T::Value>, DeError> {
        match self.tracer.take() {
            Some(t) => {
                let inner = Tracer {
                    path: t.path.clone(),
                    leaves: t.leaves,
                };
                seed.deserialize(inner).map(Some)
            }
            None => Ok(None),
        }
    }
}

macro_rules! leaf {
    ($($method:ident => $visit:ident($($value:expr)?);)*) => {
        $(fn $method<V: Visitor<'de>>(self, v: V) -> Result<V::Value, DeError> {
            self.leaf();
            v.$visit($($value)?)
        })*
    };
}

impl<'de> Deserializer<'de> for Tracer<'_> {
    type Error = DeError;
    leaf! {
        deserialize_bool => visit_bool(false);
        deserialize_i8 => visit_i64(1);
        deserialize_i16 => visit_i64(1);
        deserialize_i32 => visit_i64(1);
        deserialize_i64 => visit_i64(1);
        deserialize_u8 => visit_u64(1);
        deserialize_u16 => visit_u64(1);
        deserialize_u32 => visit_u64(1);
        deserialize_u64 => visit_u64(1);
        deserialize_f32 => visit_f64(1.0);
        deserialize_f64 => visit_f64(1.0);
        deserialize_char => visit_char('x');
        deserialize_str => visit_str("x");
        deserialize_string => visit_str("x");
        deserialize_bytes => visit_bytes(b"x");
        deserialize_byte_buf => visit_bytes(b"x");
        deserialize_unit => visit_unit();
    }
    fn deserialize_any<V: Visitor<'de>>(self, _: V) -> Result<V::Value, DeError> {
        Err(de::Error::custom(format!(
            "{}: a self-describing type the tracer cannot follow",
            self.path
        )))
    }
    fn deserialize_option<V: Visitor<'de>>(self, v: V) -> Result<V::Value, DeError> {
        v.visit_some(self)
    }
    fn deserialize_unit_struct<V: Visitor<'de>>(
        self,
        _: &'static str,
        v: V,
    ) -> Result<V::Value, DeError> {
        self.deserialize_unit(v)
    }
    fn deserialize_newtype_struct<V: Visitor<'de>>(
        self,
        _: &'static str,
        v: V,
    ) -> Result<V::Value, DeError> {
        v.visit_newtype_struct(self)
    }
    fn deserialize_seq<V: Visitor<'de>>(mut self, v: V) -> Result<V::Value, DeError> {
        v.visit_seq(One {
            tracer: Some(&mut self),
        })
    }
    fn deserialize_tuple<V: Visitor<'de>>(self, _: usize, v: V) -> Result<V::Value, DeError> {
        self.deserialize_seq(v)
    }
    fn deserialize_tuple_struct<V: Visitor<'de>>(
        self,
        _: &'static str,
        _: usize,
        v: V,
    ) -> Result<V::Value, DeError> {
        self.deserialize_seq(v)
    }
    fn deserialize_map<V: Visitor<'de>>(self, _: V) -> Result<V::Value, DeError> {
        Err(de::Error::custom(format!(
            "{}: a map of free keys is not a schema",
            self.path
        )))
    }
    fn deserialize_struct<V: Visitor<'de>>(
        mut self,
        name: &'static str,
        fields: &'static [&'static str],
        v: V,
    ) -> Result<V::Value, DeError> {
        v.visit_map(Fields {
            tracer: &mut self,
            fields,
            next: 0,
            spanned: name == SPANNED,
        })
    }
    fn deserialize_enum<V: Visitor<'de>>(
        self,
        _: &'static str,
        variants: &'static [&'static str],
        v: V,
    ) -> Result<V::Value, DeError> {
        self.leaf();
        v.visit_enum(BorrowedStrDeserializer::<DeError>::new(variants[0]))
    }
    fn deserialize_identifier<V: Visitor<'de>>(self, v: V) -> Result<V::Value, DeError> {
        self.deserialize_str(v)
    }
    fn deserialize_ignored_any<V: Visitor<'de>>(self, v: V) -> Result<V::Value, DeError> {
        v.visit_unit()
    }
}

/// Every leaf key of the schema, dotted.
fn schema_keys() -> BTreeSet<String> {
    let mut leaves = BTreeSet::new();
    let tracer = Tracer {
        path: String::new(),
        leaves: &mut leaves,
    };
    <RawConfig as serde::Deserialize>::deserialize(tracer).expect("the tracer walks RawConfig");
    leaves
}

fn page() -> String {
    std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/configuration.md"))
        .expect("docs/configuration.md")
}

/// The page's fenced blocks of one language, with the line each starts on.
fn blocks(text: &str, lang: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    let mut current: Option<(usize, String)> = None;
    for (i, line) in text.lines().enumerate() {
        match current.as_mut() {
            None if line.trim_start().starts_with("```") => {
                let info = line.trim_start().trim_start_matches('`').trim();
                current = Some((i + 1, String::new()));
                if info != lang {
                    current.as_mut().unwrap().0 = 0; // a block of another language: skipped
                }
            }
            None => {}
            Some(_) if line.trim_start().starts_with("```") => {
                let (at, body) = current.take().unwrap();
                if at != 0 {
                    out.push((at, body));
                }
            }
            Some((_, body)) => {
                body.push_str(line);
                body.push('\n');
            }
        }
    }
    out
}

/// The dotted leaf keys of a TOML document; `[[axis]]` tables are returned apart, each axis's
/// sub-tables with their keys (`controller.tune.kp`) and its own `name`, `node_id` as `axis.*`.
fn doc_keys(
    value: &toml::Table,
    prefix: &str,
    out: &mut BTreeSet<String>,
    axes: &mut BTreeSet<String>,
) {
    for (k, v) in value {
        let path = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Table(t) => doc_keys(t, &path, out, axes),
            toml::Value::Array(items) if prefix.is_empty() && k == "axis" => {
                for item in items {
                    let t = item.as_table().expect("[[axis]] is a table");
                    for (ak, av) in t {
                        match av {
                            toml::Value::Table(sub) => {
                                assert!(
                                    AXIS_TABLES.contains(&ak.as_str()),
                                    "[axis.{ak}] is not an axis table"
                                );
                                doc_keys(sub, ak, out, axes)
                            }
                            _ => {
                                axes.insert(format!("axis.{ak}"));
                            }
                        }
                    }
                }
            }
            toml::Value::Array(items)
                if items.iter().all(|i| i.is_table()) && !items.is_empty() =>
            {
                for item in items {
                    doc_keys(item.as_table().unwrap(), &path, out, axes);
                }
            }
            _ => {
                out.insert(path);
            }
        }
    }
}

#[test]
fn every_toml_example_of_the_page_parses_and_together_they_show_every_key() {
    let text = page();
    let examples = blocks(&text, "toml");
    assert!(
        examples.len() >= 4,
        "the page's TOML examples: {}",
        examples.len()
    );
    let (mut shown, mut axis_keys) = (BTreeSet::new(), BTreeSet::new());
    for (line, body) in &examples {
        let path = Path::new("docs/configuration.md");
        let axes = AxesConfig::parse(body, path).unwrap_or_else(|e| {
            panic!("the example at docs/configuration.md:{line} does not parse: {e}")
        });
        // The one-axis reading of the tools too.
        Config::parse(body, path).unwrap_or_else(|e| panic!("docs/configuration.md:{line}: {e}"));
        assert!(!axes.axes.is_empty());
        let table: toml::Table = body.parse().expect("TOML");
        doc_keys(&table, "", &mut shown, &mut axis_keys);
    }
    let schema = schema_keys();
    let missing: Vec<_> = schema.difference(&shown).collect();
    let extra: Vec<_> = shown.difference(&schema).collect();
    assert!(
        missing.is_empty(),
        "keys of the schema no example of the page shows: {missing:?}"
    );
    assert!(
        extra.is_empty(),
        "keys the page shows that the schema lacks: {extra:?}"
    );
    assert_eq!(
        axis_keys,
        BTreeSet::from(["axis.name".to_string(), "axis.node_id".to_string()]),
        "the [[axis]] example's own keys"
    );
}

#[test]
fn the_key_tables_list_exactly_the_schema() {
    let text = page();
    // Under each "### [table]" heading, the first column of the table rows: `key`.
    let mut listed: BTreeMap<String, usize> = BTreeMap::new();
    let mut section: Option<String> = None;
    for (i, line) in text.lines().enumerate() {
        if let Some(h) = line.strip_prefix("### ") {
            let h = h.trim();
            section = if h == "top level" {
                Some(String::new())
            } else if h == "[[axis]]" {
                Some("axis".into())
            } else if let Some(t) = h.strip_prefix("[[").and_then(|h| h.strip_suffix("]]")) {
                Some(t.to_string())
            } else {
                h.strip_prefix('[')
                    .and_then(|h| h.split(']').next())
                    .map(str::to_string)
            };
            continue;
        }
        if line.starts_with("## ") {
            section = None;
        }
        let (Some(s), Some(rest)) = (section.as_ref(), line.strip_prefix("| `")) else {
            continue;
        };
        let key = rest.split('`').next().unwrap();
        let path = if s.is_empty() {
            key.to_string()
        } else {
            format!("{s}.{key}")
        };
        if let Some(prev) = listed.insert(path.clone(), i + 1) {
            panic!("{path} listed twice, lines {prev} and {}", i + 1);
        }
    }
    let listed: BTreeSet<String> = listed.into_keys().collect();
    let mut schema = schema_keys();
    // `[drive].sdo` is listed as the array itself and its keys under [[drive.sdo]].
    schema.insert("drive.sdo".into());
    schema.insert("axis.name".into());
    schema.insert("axis.node_id".into());
    let missing: Vec<_> = schema.difference(&listed).collect();
    let extra: Vec<_> = listed.difference(&schema).collect();
    assert!(
        missing.is_empty(),
        "keys of the schema the page's tables do not list: {missing:?}"
    );
    assert!(
        extra.is_empty(),
        "keys the page's tables list that the schema lacks: {extra:?}"
    );
}

#[test]
fn the_tracer_sees_renamed_and_nested_keys() {
    // The tracer itself, against keys written by hand from src/config/raw.rs: a `rename`
    // (`type`), a Spanned field, a nested table and an array of tables.
    let keys = schema_keys();
    for k in [
        "drive.sdo.type",
        "drive.sdo.index",
        "rotor.load.stiffness",
        "controller.tune.rho",
        "name",
    ] {
        assert!(keys.contains(k), "{k} not traced: {keys:?}");
    }
    assert!(
        !keys.iter().any(|k| k.contains("serde_spanned")),
        "{keys:?}"
    );
}
