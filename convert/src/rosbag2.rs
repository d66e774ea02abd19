//! ROS 2 bag folders: what `metadata.yaml` says about the storage files.
//!
//! A rosbag2 folder is a `metadata.yaml` and one or more storage files (split bags, in the
//! order `relative_file_paths` lists them). Folders with MCAP storage (the default since ROS 2
//! Iron) are read by the native MCAP reader ([`crate::mcap::McapRecording::open_bag`]); sqlite3
//! folders go through `rosbags` ([`crate::rosbag`]). Compression as rosbag2 writes it:
//! `compression_mode: message` compresses each payload (zstd), `file` each storage file as a
//! whole (`NAME.mcap.zstd`).
//!
//! Only the keys needed here are read, with a small reader of the YAML subset rosbag2 and
//! rosbags write (nested mappings, block and flow lists, plain or quoted scalars).

use std::path::{Path, PathBuf};

use crate::error::{Error, MetadataProblem, ReadProblem, Result};

/// The metadata file of a bag folder.
pub const METADATA_FILE: &str = "metadata.yaml";

/// How a bag's payloads are compressed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Compression {
    /// Plain payloads.
    #[default]
    None,
    /// Each message payload is a zstd frame.
    MessageZstd,
    /// Each storage file is one zstd stream.
    FileZstd,
}

/// What a bag folder's `metadata.yaml` says.
#[derive(Debug, Clone, PartialEq)]
pub struct BagMetadata {
    /// `mcap`, `sqlite3`, ...
    pub storage: String,
    /// The storage files, in order, as paths inside the folder.
    pub files: Vec<PathBuf>,
    /// How payloads are compressed.
    pub compression: Compression,
}

impl BagMetadata {
    /// Read `FOLDER/metadata.yaml`; errors name the file.
    pub fn load(folder: &Path) -> Result<Self> {
        let path = folder.join(METADATA_FILE);
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        Self::parse(folder, &text).map_err(|problem| Error::Read {
            path,
            problem: ReadProblem::Metadata(problem),
        })
    }

    /// Parse the text of `metadata.yaml` of `folder`.
    pub fn parse(folder: &Path, text: &str) -> std::result::Result<Self, MetadataProblem> {
        let lines = yaml_lines(text);
        let storage = scalar(&lines, "storage_identifier").unwrap_or_default();
        if storage.is_empty() {
            return Err(MetadataProblem::NoStorage);
        }
        let mut names = list(&lines, "relative_file_paths");
        if names.is_empty() {
            // `files: - path: NAME` (newer versions list both)
            names = lines
                .iter()
                .filter(|l| l.key == "path" && l.item)
                .map(|l| l.value.clone())
                .collect();
        }
        if names.is_empty() {
            return Err(MetadataProblem::NoFiles);
        }
        let mode = scalar(&lines, "compression_mode")
            .unwrap_or_default()
            .to_ascii_lowercase();
        let format = scalar(&lines, "compression_format")
            .unwrap_or_default()
            .to_ascii_lowercase();
        let compression = match (mode.as_str(), format.as_str()) {
            ("" | "none", _) => Compression::None,
            ("message", "zstd") => Compression::MessageZstd,
            ("file", "zstd") => Compression::FileZstd,
            _ => {
                return Err(MetadataProblem::Compression { mode, format });
            }
        };
        let files = names
            .into_iter()
            .map(|n| {
                // Older rosbag2 versions wrote the paths with the folder's name in front.
                let p = Path::new(&n);
                let inside = folder.join(p);
                if inside.exists() {
                    return inside;
                }
                match p.file_name() {
                    Some(name) if folder.join(name).exists() => folder.join(name),
                    _ => inside,
                }
            })
            .collect();
        Ok(Self {
            storage,
            files,
            compression,
        })
    }
}

/// Whether `path` is a bag folder whose `metadata.yaml` names MCAP storage.
pub fn is_mcap_folder(path: &Path) -> bool {
    if !path.is_dir() {
        return false;
    }
    std::fs::read_to_string(path.join(METADATA_FILE))
        .ok()
        .and_then(|text| scalar(&yaml_lines(&text), "storage_identifier"))
        .is_some_and(|s| s.eq_ignore_ascii_case("mcap"))
}

/// One `key: value` or `- value` line.
#[derive(Debug)]
struct Line {
    indent: usize,
    /// Started with `- `.
    item: bool,
    key: String,
    value: String,
}

fn yaml_lines(text: &str) -> Vec<Line> {
    let mut out = Vec::new();
    for raw in text.lines() {
        let trimmed = raw.trim_start();
        if trimmed.is_empty() || trimmed.starts_with('#') {
            continue;
        }
        let indent = raw.len() - trimmed.len();
        let (item, rest) = match trimmed.strip_prefix("- ") {
            Some(r) => (true, r.trim_start()),
            None if trimmed == "-" => (true, ""),
            None => (false, trimmed),
        };
        let (key, value) = match split_key(rest) {
            Some((k, v)) => (k.to_string(), v),
            None => (String::new(), rest),
        };
        out.push(Line {
            indent,
            item,
            key,
            value: unquote(value.trim()),
        });
    }
    out
}

/// `key: value` -> (key, value); a quoted scalar or a value without `: ` is not a key.
fn split_key(s: &str) -> Option<(&str, &str)> {
    if s.starts_with('"') || s.starts_with('\'') {
        return None;
    }
    if let Some(k) = s.strip_suffix(':') {
        return Some((k.trim(), ""));
    }
    let i = s.find(": ")?;
    Some((s[..i].trim(), &s[i + 2..]))
}

fn unquote(s: &str) -> String {
    let s = s.split(" #").next().unwrap_or(s).trim();
    if s.len() >= 2
        && ((s.starts_with('"') && s.ends_with('"')) || (s.starts_with('\'') && s.ends_with('\'')))
    {
        return s[1..s.len() - 1].to_string();
    }
    if s == "~" || s == "null" {
        return String::new();
    }
    s.to_string()
}

fn scalar(lines: &[Line], key: &str) -> Option<String> {
    lines
        .iter()
        .find(|l| l.key == key && !l.item)
        .map(|l| l.value.clone())
}

/// The items of the list under `key`: block style (`- a` lines at the key's indentation or
/// deeper) or flow style (`key: [a, b]`).
fn list(lines: &[Line], key: &str) -> Vec<String> {
    let Some(at) = lines.iter().position(|l| l.key == key && !l.item) else {
        return Vec::new();
    };
    let head = &lines[at];
    if let Some(flow) = head
        .value
        .strip_prefix('[')
        .and_then(|v| v.strip_suffix(']'))
    {
        return flow
            .split(',')
            .map(|v| unquote(v.trim()))
            .filter(|v| !v.is_empty())
            .collect();
    }
    let mut out = Vec::new();
    for l in &lines[at + 1..] {
        if !l.item || l.indent < head.indent || !l.key.is_empty() {
            break;
        }
        out.push(l.value.clone());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const ROSBAG2: &str = r#"rosbag2_bagfile_information:
  version: 5
  storage_identifier: mcap
  duration:
    nanoseconds: 151137181
  topics_with_message_count:
    - topic_metadata:
        name: /array_topic
        offered_qos_profiles: "- history: 3\n  depth: 4"
      message_count: 4
  compression_format: ""
  compression_mode: ""
  relative_file_paths:
    - cdr_test_0.mcap
    - cdr_test_1.mcap
  files:
    - path: cdr_test_0.mcap
      message_count: 7
  custom_data: ~
"#;

    #[test]
    fn rosbag2_metadata_gives_files_in_order_and_compression() {
        let m = BagMetadata::parse(Path::new("/bags/b"), ROSBAG2).unwrap();
        assert_eq!(m.storage, "mcap");
        assert_eq!(
            m.files,
            vec![
                PathBuf::from("/bags/b/cdr_test_0.mcap"),
                PathBuf::from("/bags/b/cdr_test_1.mcap")
            ]
        );
        assert_eq!(m.compression, Compression::None);
        // ruamel (rosbags) writes lists at the key's indentation
        let rosbags = "rosbag2_bagfile_information:\n  compression_format: zstd\n  compression_mode: message\n  relative_file_paths:\n  - a_0.mcap\n  - a_1.mcap\n  storage_identifier: mcap\n";
        let m = BagMetadata::parse(Path::new("b"), rosbags).unwrap();
        assert_eq!(m.files.len(), 2);
        assert_eq!(m.compression, Compression::MessageZstd);
        let flow = "storage_identifier: 'mcap'\nrelative_file_paths: [x.mcap.zstd]\ncompression_mode: FILE\ncompression_format: zstd\n";
        let m = BagMetadata::parse(Path::new("b"), flow).unwrap();
        assert_eq!(m.files, vec![PathBuf::from("b/x.mcap.zstd")]);
        assert_eq!(m.compression, Compression::FileZstd);
        assert!(BagMetadata::parse(Path::new("b"), "version: 5\n").is_err());
        let lz4 = "storage_identifier: mcap\nrelative_file_paths: [x.mcap]\ncompression_mode: file\ncompression_format: lz4\n";
        let err = BagMetadata::parse(Path::new("b"), lz4).unwrap_err();
        assert_eq!(
            err,
            MetadataProblem::Compression {
                mode: "file".into(),
                format: "lz4".into()
            }
        );
        assert!(err.to_string().contains("lz4"));
    }
}
