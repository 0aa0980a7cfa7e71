//! The names a type's own `Deserialize` knows: the keys of a configuration table (every field
//! of every table, nested tables and optional ones included) and the variants of an enum. What
//! a list of table names, key names or command names is checked against, or derived from, so
//! that no such list is kept by hand beside the type it lists.
//!
//! Both are read by running the type's `Deserialize` against a deserializer of this module that
//! answers every question serde asks with "yes, and here is an empty one": every struct with all
//! of its fields (serde passes their names, renamed as written in a file), every `Option` as
//! `Some`, every list empty, every enum as its first variant. No value of the type is kept.
//!
//! Pure: no I/O, no allocation beyond the names' paths, never used on the real-time path.

use std::cell::RefCell;
use std::fmt;

use serde::de::value::{BorrowedStrDeserializer, MapDeserializer};
use serde::de::{self, DeserializeOwned, IntoDeserializer, Visitor};
use serde::forward_to_deserialize_any;

/// What a key holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KeyKind {
    /// A table of keys (a struct): `[controller.tune]`.
    Table,
    /// One value (a number, string, boolean, enum word).
    Value,
    /// A list (`[[drive.sdo]]`): one key, compared whole.
    List,
}

/// One key of a table type, with its path from the top (`["controller", "tune", "kp"]`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Key {
    /// The names from the top-level table down to the key.
    pub path: Vec<&'static str>,
    /// What it holds.
    pub kind: KeyKind,
    /// An `Option`: a file may leave it out and it is then "not set".
    pub optional: bool,
}

impl Key {
    /// The path joined with dots: `controller.tune.kp`.
    pub fn dotted(&self) -> String {
        self.path.join(".")
    }

    /// A value or a list: what a file writes as `key = …`.
    pub fn is_leaf(&self) -> bool {
        self.kind != KeyKind::Table
    }
}

/// Why the names of a type could not be read: the type asked for something this module does not
/// answer (a self-describing `deserialize_any`, say), named by serde's message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SchemaError(String);

impl fmt::Display for SchemaError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "cannot read the type's names: {}", self.0)
    }
}

impl std::error::Error for SchemaError {}

/// The error of the deserializers here: either serde's own message, or the variant names serde
/// handed over (what [`variants`] is after).
#[derive(Debug)]
enum Stop {
    Variants(&'static [&'static str]),
    Message(String),
}

impl fmt::Display for Stop {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Stop::Variants(v) => write!(f, "variants {v:?}"),
            Stop::Message(m) => f.write_str(m),
        }
    }
}

impl std::error::Error for Stop {}

impl de::Error for Stop {
    fn custom<T: fmt::Display>(msg: T) -> Self {
        Stop::Message(msg.to_string())
    }

    fn unknown_variant(_variant: &str, expected: &'static [&'static str]) -> Self {
        Stop::Variants(expected)
    }
}

/// Every key of `T` (a table type such as [`super::RawConfig`]), each table before its keys, in
/// the order of the type's fields. The private fields of `toml::Spanned` are not keys: a
/// spanned value is the value.
pub fn keys<T: DeserializeOwned>() -> Result<Vec<Key>, SchemaError> {
    let out = RefCell::new(Vec::new());
    let tracer = Tracer {
        path: Vec::new(),
        optional: false,
        out: &out,
    };
    match T::deserialize(tracer) {
        Ok(_) => Ok(out.into_inner()),
        Err(e) => Err(SchemaError(e.to_string())),
    }
}

/// The variant names of the enum `T` as a file or a request writes them (renames applied):
/// for an internally tagged enum (`#[serde(tag = "…")]`) give its tag's key as `tag`; for any
/// other enum `tag` is not used. `None` when `T` is not an enum.
pub fn variants<T: DeserializeOwned>(tag: &str) -> Option<&'static [&'static str]> {
    match T::deserialize(Probe { tag }) {
        Err(Stop::Variants(v)) => Some(v),
        _ => None,
    }
}

/// Asks for the variant names: an enum's `deserialize_enum` receives them; an internally tagged
/// one reads a map whose tag names no variant, and serde's "unknown variant" carries them.
struct Probe<'t> {
    tag: &'t str,
}

impl<'de> de::Deserializer<'de> for Probe<'_> {
    type Error = Stop;

    fn deserialize_any<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Stop> {
        // "" names no variant of a derived enum.
        let entries = std::iter::once((self.tag.to_string(), String::new()));
        visitor.visit_map(MapDeserializer::new(entries))
    }

    fn deserialize_enum<V: Visitor<'de>>(
        self,
        _name: &'static str,
        variants: &'static [&'static str],
        _visitor: V,
    ) -> Result<V::Value, Stop> {
        Err(Stop::Variants(variants))
    }

    forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string
        bytes byte_buf option unit unit_struct newtype_struct seq tuple
        tuple_struct map struct identifier ignored_any
    }
}

/// Walks a type's fields, recording each key's path.
struct Tracer<'a> {
    path: Vec<&'static str>,
    optional: bool,
    out: &'a RefCell<Vec<Key>>,
}

impl<'a> Tracer<'a> {
    fn record(&self, kind: KeyKind) {
        if !self.path.is_empty() {
            self.out.borrow_mut().push(Key {
                path: self.path.clone(),
                kind,
                optional: self.optional,
            });
        }
    }

    fn child(&self, field: &'static str) -> Tracer<'a> {
        let mut path = self.path.clone();
        path.push(field);
        Tracer {
            path,
            optional: false,
            out: self.out,
        }
    }
}

/// The name `toml::Spanned` gives its private struct.
const SPANNED: &str = "$__serde_spanned_private_Spanned";

impl<'de> de::Deserializer<'de> for Tracer<'_> {
    type Error = Stop;

    fn deserialize_any<V: Visitor<'de>>(self, _visitor: V) -> Result<V::Value, Stop> {
        Err(Stop::Message(format!(
            "{}: a self-describing value (deserialize_any) has no fixed keys",
            self.path.join(".")
        )))
    }

    fn deserialize_bool<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Stop> {
        self.record(KeyKind::Value);
        visitor.visit_bool(false)
    }

    fn deserialize_i8<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Stop> {
        self.deserialize_i64(visitor)
    }
    fn deserialize_i16<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Stop> {
        self.deserialize_i64(visitor)
    }
    fn deserialize_i32<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Stop> {
        self.deserialize_i64(visitor)
    }
    fn deserialize_i64<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Stop> {
        self.record(KeyKind::Value);
        visitor.visit_i64(0)
    }
    fn deserialize_u8<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Stop> {
        self.deserialize_u64(visitor)
    }
    fn deserialize_u16<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Stop> {
        self.deserialize_u64(visitor)
    }
    fn deserialize_u32<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Stop> {
        self.deserialize_u64(visitor)
    }
    fn deserialize_u64<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Stop> {
        self.record(KeyKind::Value);
        visitor.visit_u64(0)
    }
    fn deserialize_f32<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Stop> {
        self.deserialize_f64(visitor)
    }
    fn deserialize_f64<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Stop> {
        self.record(KeyKind::Value);
        visitor.visit_f64(0.0)
    }
    fn deserialize_char<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Stop> {
        self.record(KeyKind::Value);
        visitor.visit_char(' ')
    }
    fn deserialize_str<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Stop> {
        self.record(KeyKind::Value);
        visitor.visit_borrowed_str("")
    }
    fn deserialize_string<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Stop> {
        self.deserialize_str(visitor)
    }
    fn deserialize_bytes<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Stop> {
        self.record(KeyKind::Value);
        visitor.visit_borrowed_bytes(&[])
    }
    fn deserialize_byte_buf<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Stop> {
        self.deserialize_bytes(visitor)
    }

    fn deserialize_option<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Stop> {
        visitor.visit_some(Tracer {
            optional: true,
            ..self
        })
    }

    fn deserialize_unit<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Stop> {
        self.record(KeyKind::Value);
        visitor.visit_unit()
    }
    fn deserialize_unit_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        visitor: V,
    ) -> Result<V::Value, Stop> {
        self.deserialize_unit(visitor)
    }
    fn deserialize_newtype_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        visitor: V,
    ) -> Result<V::Value, Stop> {
        visitor.visit_newtype_struct(self)
    }

    fn deserialize_seq<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Stop> {
        self.record(KeyKind::List);
        visitor.visit_seq(de::value::SeqDeserializer::new(std::iter::empty::<()>()))
    }
    fn deserialize_tuple<V: Visitor<'de>>(self, _len: usize, visitor: V) -> Result<V::Value, Stop> {
        self.deserialize_seq(visitor)
    }
    fn deserialize_tuple_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        _len: usize,
        visitor: V,
    ) -> Result<V::Value, Stop> {
        self.deserialize_seq(visitor)
    }

    fn deserialize_map<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Stop> {
        // A map of free keys (not a table of fixed ones): one value.
        self.record(KeyKind::Value);
        visitor.visit_map(MapDeserializer::new(std::iter::empty::<((), ())>()))
    }

    fn deserialize_struct<V: Visitor<'de>>(
        self,
        name: &'static str,
        fields: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, Stop> {
        let spanned = name == SPANNED;
        if !spanned {
            self.record(KeyKind::Table);
        }
        visitor.visit_map(Fields {
            tracer: self,
            fields,
            next: 0,
            spanned,
        })
    }

    fn deserialize_enum<V: Visitor<'de>>(
        self,
        _name: &'static str,
        variants: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, Stop> {
        self.record(KeyKind::Value);
        let first = variants
            .first()
            .ok_or_else(|| Stop::Message("an enum without variants".into()))?;
        visitor.visit_enum(first.into_deserializer())
    }

    fn deserialize_identifier<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Stop> {
        self.deserialize_str(visitor)
    }

    fn deserialize_ignored_any<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Stop> {
        visitor.visit_unit()
    }
}

/// A struct's fields, in order, each value traced under its name.
struct Fields<'a> {
    tracer: Tracer<'a>,
    fields: &'static [&'static str],
    next: usize,
    /// `toml::Spanned`'s private struct: its value is the key itself, its span no key.
    spanned: bool,
}

impl<'de> de::MapAccess<'de> for Fields<'_> {
    type Error = Stop;

    fn next_key_seed<K: de::DeserializeSeed<'de>>(
        &mut self,
        seed: K,
    ) -> Result<Option<K::Value>, Stop> {
        match self.fields.get(self.next) {
            Some(&f) => seed.deserialize(BorrowedStrDeserializer::new(f)).map(Some),
            None => Ok(None),
        }
    }

    fn next_value_seed<V: de::DeserializeSeed<'de>>(&mut self, seed: V) -> Result<V::Value, Stop> {
        let field = self.fields[self.next];
        self.next += 1;
        if self.spanned {
            if field.ends_with("value") {
                return seed.deserialize(Tracer {
                    path: self.tracer.path.clone(),
                    optional: self.tracer.optional,
                    out: self.tracer.out,
                });
            }
            return seed.deserialize(0_u64.into_deserializer());
        }
        seed.deserialize(self.tracer.child(field))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Deserialize)]
    #[allow(dead_code)]
    struct Inner {
        a: f64,
        #[serde(rename = "type")]
        kind: toml::Spanned<String>,
    }

    #[derive(Deserialize)]
    #[allow(dead_code)]
    #[serde(rename_all = "kebab-case")]
    enum Word {
        FirstOne,
        Second,
    }

    #[derive(Deserialize)]
    #[allow(dead_code)]
    #[serde(deny_unknown_fields)]
    struct Outer {
        name: Option<String>,
        inner: Inner,
        maybe: Option<Inner>,
        list: Vec<Inner>,
        #[serde(default)]
        word: Option<Word>,
    }

    #[derive(Deserialize)]
    #[allow(dead_code)]
    #[serde(tag = "cmd", rename_all = "kebab-case")]
    enum Tagged {
        Go { x: f64 },
        FaultReset {},
    }

    #[test]
    fn every_key_of_a_table_type_with_its_kind() {
        let k = keys::<Outer>().unwrap();
        let got: Vec<(String, KeyKind, bool)> =
            k.iter().map(|k| (k.dotted(), k.kind, k.optional)).collect();
        use KeyKind::*;
        let want = [
            ("name", Value, true),
            ("inner", Table, false),
            ("inner.a", Value, false),
            ("inner.type", Value, false),
            ("maybe", Table, true),
            ("maybe.a", Value, false),
            ("maybe.type", Value, false),
            ("list", List, false),
            ("word", Value, true),
        ]
        .map(|(p, k, o)| (p.to_string(), k, o));
        assert_eq!(got, want);
    }

    #[test]
    fn the_variants_of_an_enum_as_written() {
        assert_eq!(variants::<Word>(""), Some(&["first-one", "second"][..]));
        assert_eq!(variants::<Tagged>("cmd"), Some(&["go", "fault-reset"][..]));
        assert_eq!(variants::<Inner>(""), None);
    }
}
