//! The staging folder: an export is written into a hidden folder beside its output and
//! renamed into place at the end, so an interrupted export leaves no partial output.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// A hidden folder beside the output that becomes the output on [`Staging::publish`] and
/// is removed otherwise (on drop).
pub struct Staging {
    dir: PathBuf,
    out: PathBuf,
    published: bool,
}

fn io(path: &Path, action: &'static str) -> impl FnOnce(std::io::Error) -> Error {
    let path = path.to_path_buf();
    move |source| Error::Io {
        path,
        action,
        source,
    }
}

impl Staging {
    /// Creates `.<name>.export-<pid>.tmp` beside `out`; refuses an existing `out` unless
    /// `overwrite`.
    pub fn new(out: &Path, overwrite: bool) -> Result<Staging> {
        if out.exists() && !overwrite {
            return Err(Error::OutputExists {
                path: out.to_path_buf(),
            });
        }
        let name = out
            .file_name()
            .ok_or_else(|| Error::NotAFolderName {
                path: out.to_path_buf(),
            })?
            .to_string_lossy()
            .into_owned();
        let parent = match out.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        std::fs::create_dir_all(&parent).map_err(io(&parent, "creating"))?;
        let dir = parent.join(format!(".{name}.export-{}.tmp", std::process::id()));
        if dir.exists() {
            std::fs::remove_dir_all(&dir).map_err(io(&dir, "removing"))?;
        }
        std::fs::create_dir_all(&dir).map_err(io(&dir, "creating"))?;
        Ok(Staging {
            dir,
            out: out.to_path_buf(),
            published: false,
        })
    }

    /// The folder to write into.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Moves the staged folder into place (replacing an old output).
    pub fn publish(mut self) -> Result<()> {
        if self.out.exists() {
            let old = self.dir.with_extension("old");
            std::fs::rename(&self.out, &old)
                .map_err(io(&self.out, "moving the old output aside"))?;
            std::fs::rename(&self.dir, &self.out).map_err(io(&self.out, "renaming into place"))?;
            std::fs::remove_dir_all(&old).map_err(io(&old, "removing"))?;
        } else {
            std::fs::rename(&self.dir, &self.out).map_err(io(&self.out, "renaming into place"))?;
        }
        self.published = true;
        Ok(())
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.published {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_staged_folder_appears_whole_or_not_at_all() {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("out");
        {
            let s = Staging::new(&out, false).unwrap();
            std::fs::write(s.dir().join("a"), b"1").unwrap();
            // Dropped unpublished: nothing remains.
        }
        assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0);
        let s = Staging::new(&out, false).unwrap();
        std::fs::write(s.dir().join("a"), b"1").unwrap();
        s.publish().unwrap();
        assert_eq!(std::fs::read(out.join("a")).unwrap(), b"1");
        assert!(matches!(
            Staging::new(&out, false),
            Err(Error::OutputExists { .. })
        ));
        let s = Staging::new(&out, true).unwrap();
        std::fs::write(s.dir().join("b"), b"2").unwrap();
        s.publish().unwrap();
        assert!(!out.join("a").exists() && out.join("b").exists());
        assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 1);
    }
}
