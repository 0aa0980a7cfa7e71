//! The host-side zero of each axis (`ctl home`), kept in `[daemon].state` across restarts: one
//! small JSON file per axis, `NAME.zero.json` = `{"axis":NAME,"zero":RAD}`, RAD the drive's
//! position (0x6064 over its counts per radian) that counts as 0.
//!
//! Written atomically (a temporary file in the same directory, flushed to disk, renamed over
//! the old one, the directory synced), so a crash leaves the old zero or the new one, never half
//! a file. A file that cannot be read or parsed refuses the start, naming it: a zero silently
//! lost would move every target. Services thread only; never the RT side.

use std::fs::{self, File};
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// The file of axis `name`'s zero in `dir`.
pub fn path(dir: &Path, name: &str) -> PathBuf {
    dir.join(format!("{name}.zero.json"))
}

/// Axis `name`'s kept zero, rad (0 when none was ever taken: no file).
pub fn load(dir: &Path, name: &str) -> Result<f64, String> {
    let p = path(dir, name);
    let text = match fs::read_to_string(&p) {
        Ok(t) => t,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(0.0),
        Err(e) => return Err(format!("{}: {e}", p.display())),
    };
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| {
        format!(
            "{}: not the JSON of a zero ({e}); remove it to start from the drive's own zero",
            p.display()
        )
    })?;
    match (v["axis"].as_str(), v["zero"].as_f64()) {
        (Some(a), Some(z)) if a == name && z.is_finite() => Ok(z),
        _ => Err(format!(
            "{}: expected {{\"axis\":{name:?},\"zero\":RAD}}, found {}; remove it to start from the drive's own zero",
            p.display(),
            text.trim()
        )),
    }
}

/// Keep axis `name`'s zero `zero` rad in `dir` (created if missing), atomically.
pub fn store(dir: &Path, name: &str, zero: f64) -> io::Result<()> {
    fs::create_dir_all(dir)?;
    let p = path(dir, name);
    let tmp = dir.join(format!(".{name}.zero.json.tmp"));
    {
        let mut f = File::create(&tmp)?;
        writeln!(f, "{}", serde_json::json!({ "axis": name, "zero": zero }))?;
        f.sync_all()?;
    }
    fs::rename(&tmp, &p)?;
    File::open(dir)?.sync_all()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_zero_is_kept_exactly_and_a_bad_file_is_refused() {
        let d = std::env::temp_dir().join(format!("fracaxis-zero-{}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        assert_eq!(load(&d, "a"), Ok(0.0), "no file: zero 0");
        store(&d, "a", 12.345_678_901_234_567).unwrap();
        store(&d, "b", -0.1).unwrap();
        assert_eq!(load(&d, "a"), Ok(12.345_678_901_234_567));
        store(&d, "a", 7.25).unwrap();
        assert_eq!(load(&d, "a"), Ok(7.25));
        assert_eq!(load(&d, "b"), Ok(-0.1));
        let names: Vec<String> = fs::read_dir(&d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names.len(), 2, "no temporary file left: {names:?}");
        fs::write(path(&d, "a"), "{\"axis\":\"other\",\"zero\":1}").unwrap();
        let e = load(&d, "a").unwrap_err();
        assert!(e.contains("a.zero.json") && e.contains("remove it"), "{e}");
        fs::write(path(&d, "a"), "12").unwrap();
        assert!(load(&d, "a").is_err());
        let _ = fs::remove_dir_all(&d);
    }
}
