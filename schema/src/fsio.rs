//! Atomic files and JSON files: the one way every tracekit crate writes a file.
//!
//! A file is written under a hidden temporary name beside its target (`DIR/.NAME.PID.tmp`,
//! so a folder listing skips it and two processes never share one) and renamed into place
//! once complete: an interrupted run leaves the old file or the new one, never half of one.
//! The temporary file is removed when writing fails. JSON files are pretty-printed with a
//! trailing newline; reading one names the file in the error.
//!
//! ```
//! use tracekit_schema::fsio;
//! let dir = tempfile::tempdir()?;
//! let path = dir.path().join("summary.json");
//! fsio::save_json(&path, &serde_json::json!({"episodes": 3}))?;
//! let back: serde_json::Value = fsio::load_json(&path)?;
//! assert_eq!(back["episodes"], 3);
//! fsio::write_bytes_atomic(&dir.path().join("notes.txt"), b"done\n")?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::{Error, Result};

/// `DIR/.NAME.PID.tmp`: the temporary name `path` is written under, hidden so that readers
/// listing a folder skip it, with the process id so that two processes never share one.
pub fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.{}.tmp", std::process::id()))
}

/// Writes `path` atomically: `write` fills the temporary file (given with its path, for error
/// messages), which is then synced and renamed into place; on any error the temporary file is
/// removed and `path` is left as it was.
pub fn write_atomic<T, E: From<Error>>(
    path: &Path,
    write: impl FnOnce(&mut File, &Path) -> std::result::Result<T, E>,
) -> std::result::Result<T, E> {
    let tmp = temp_path(path);
    let result = (|| -> std::result::Result<T, E> {
        let mut file = File::create(&tmp).map_err(|e| Error::io("creating", &tmp, e))?;
        let value = write(&mut file, &tmp)?;
        file.sync_all().map_err(|e| Error::io("syncing", &tmp, e))?;
        drop(file);
        commit(&tmp, path)?;
        Ok(value)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Writes `bytes` to `path` atomically.
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |file, tmp| {
        file.write_all(bytes)
            .map_err(|e| Error::io("writing", tmp, e))
    })
}

/// Renames a finished temporary file `tmp` (see [`temp_path`]) onto `path`, for writers that
/// stream into the temporary file over many calls; removes `tmp` when the rename fails.
pub fn commit(tmp: &Path, path: &Path) -> Result<()> {
    std::fs::rename(tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(tmp);
        Error::io("renaming into place", path, e)
    })
}

/// Saves `value` to `path` atomically as pretty-printed JSON with a trailing newline.
pub fn save_json<T: Serialize + ?Sized>(path: &Path, value: &T) -> Result<()> {
    let mut text = serde_json::to_string_pretty(value).map_err(|source| Error::Json {
        path: path.to_path_buf(),
        source,
    })?;
    text.push('\n');
    write_bytes_atomic(path, text.as_bytes())
}

/// Saves `value` to `path` atomically as pretty-printed JSON without the trailing newline:
/// the layout of `dataset.json` and `shard.json` since format version 1 (kept so that a
/// dataset written today is byte-identical to one written before) and of the trainer's files.
pub fn save_json_without_newline<T: Serialize + ?Sized>(path: &Path, value: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(value).map_err(|source| Error::Json {
        path: path.to_path_buf(),
        source,
    })?;
    write_bytes_atomic(path, text.as_bytes())
}

/// Loads the JSON file `path`; the error names the file and what is wrong with it.
pub fn load_json<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io("reading", path, e))?;
    serde_json::from_str(&text).map_err(|source| Error::Json {
        path: path.to_path_buf(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_failed_write_leaves_the_old_file_and_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.bin");
        write_bytes_atomic(&path, b"old").unwrap();
        let err = write_atomic(&path, |file, tmp| -> Result<()> {
            file.write_all(b"half")
                .map_err(|e| Error::io("writing", tmp, e))?;
            Err(Error::io(
                "writing",
                tmp,
                std::io::Error::other("disk full"),
            ))
        });
        assert!(err.is_err());
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        assert_eq!(names(dir.path()), ["a.bin"]);
    }

    #[test]
    fn json_round_trips_pretty_with_a_newline_and_errors_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.json");
        save_json(&path, &serde_json::json!({"a": [1, 2]})).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text, "{\n  \"a\": [\n    1,\n    2\n  ]\n}\n");
        let back: serde_json::Value = load_json(&path).unwrap();
        assert_eq!(back["a"][1], 2);
        std::fs::write(&path, "{").unwrap();
        let err = load_json::<serde_json::Value>(&path)
            .unwrap_err()
            .to_string();
        assert!(err.contains("x.json"), "{err}");
        let missing = load_json::<serde_json::Value>(&dir.path().join("none.json"));
        assert!(missing.unwrap_err().to_string().contains("none.json"));
        assert!(temp_path(&path).starts_with(dir.path()));
        assert!(
            temp_path(&path)
                .file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with(".x.json.")
        );
    }
}
