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

/// A file written on a thread of its own: writes are gathered into buffers of `capacity`
/// bytes that the thread hands to the kernel while the caller goes on (encoding the next
/// row group, say). The kernel's copy into the page cache and the file system's block
/// reservation are a third of writing a dataset part; they overlap the encoding this way.
///
/// [`Write::flush`] returns once everything written has reached the file; a failed write is
/// returned by the next `write` or `flush` (or [`WriteBehind::into_file`]). Dropping it
/// waits for the writes in flight and drops the file.
pub struct WriteBehind {
    buffer: Vec<u8>,
    capacity: usize,
    /// The same file, for [`WriteBehind::get_ref`] (a background sync, its metadata).
    file: File,
    /// Full buffers to the thread; `None` once it ended.
    full: Option<std::sync::mpsc::SyncSender<Vec<u8>>>,
    /// Buffers the thread wrote, back for reuse.
    emptied: std::sync::mpsc::Receiver<Vec<u8>>,
    /// Buffers sent and not yet back.
    in_flight: usize,
    thread: Option<std::thread::JoinHandle<std::io::Result<()>>>,
}

/// Buffers on their way to a [`WriteBehind`]'s thread at most, by default: a Parquet writer
/// hands over a whole row group (16 MiB of images) at once, and the encoding of the next one
/// should not wait for the kernel to take the last.
const WRITE_BEHIND_BUFFERS: usize = 20;

impl WriteBehind {
    /// `file`, written through buffers of `capacity` bytes on a thread named `name`, up to 20
    /// of them on their way.
    pub fn new(file: File, capacity: usize, name: &str) -> std::io::Result<Self> {
        Self::with_buffers(file, capacity, WRITE_BEHIND_BUFFERS, name)
    }

    /// [`WriteBehind::new`] with at most `buffers` full buffers on their way.
    pub fn with_buffers(
        file: File,
        capacity: usize,
        buffers: usize,
        name: &str,
    ) -> std::io::Result<Self> {
        let mut out = file.try_clone()?;
        let (full, incoming) = std::sync::mpsc::sync_channel::<Vec<u8>>(buffers.max(1));
        let (give_back, emptied) = std::sync::mpsc::channel();
        let thread = std::thread::Builder::new().name(name.into()).spawn(
            move || -> std::io::Result<()> {
                for mut buffer in incoming {
                    out.write_all(&buffer)?;
                    buffer.clear();
                    if give_back.send(buffer).is_err() {
                        break;
                    }
                }
                Ok(())
            },
        )?;
        Ok(Self {
            buffer: Vec::with_capacity(capacity),
            capacity: capacity.max(1),
            file,
            full: Some(full),
            emptied,
            in_flight: 0,
            thread: Some(thread),
        })
    }

    /// The file (for a sync or its metadata; bytes still in buffers are not in it yet).
    pub fn get_ref(&self) -> &File {
        &self.file
    }

    /// Everything written, in the file; the file.
    pub fn into_file(mut self) -> std::io::Result<File> {
        self.flush()?;
        self.stop()?;
        self.file.try_clone()
    }

    /// Hands the buffer to the thread.
    fn send(&mut self) -> std::io::Result<()> {
        if self.buffer.is_empty() {
            return Ok(());
        }
        let next = match self.emptied.try_recv() {
            Ok(reused) => {
                self.in_flight -= 1;
                reused
            }
            Err(_) => Vec::with_capacity(self.capacity),
        };
        let buffer = std::mem::replace(&mut self.buffer, next);
        let sent = self
            .full
            .as_ref()
            .is_some_and(|full| full.send(buffer).is_ok());
        if !sent {
            return Err(self.failure());
        }
        self.in_flight += 1;
        Ok(())
    }

    /// Ends the thread: its error, if a write failed.
    fn stop(&mut self) -> std::io::Result<()> {
        self.full = None;
        match self.thread.take().map(std::thread::JoinHandle::join) {
            None | Some(Ok(Ok(()))) => Ok(()),
            Some(Ok(Err(e))) => Err(e),
            Some(Err(_)) => Err(std::io::Error::other("the writing thread panicked")),
        }
    }

    /// Why the thread ended early.
    fn failure(&mut self) -> std::io::Error {
        match self.stop() {
            Err(e) => e,
            Ok(()) => std::io::Error::other("the writing thread has ended"),
        }
    }
}

impl Write for WriteBehind {
    fn write(&mut self, data: &[u8]) -> std::io::Result<usize> {
        let room = self.capacity - self.buffer.len();
        let n = data.len().min(room);
        self.buffer.extend_from_slice(&data[..n]);
        if self.buffer.len() == self.capacity {
            self.send()?;
        }
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.send()?;
        while self.in_flight > 0 {
            if self.emptied.recv().is_err() {
                return Err(self.failure());
            }
            self.in_flight -= 1;
        }
        Ok(())
    }
}

impl Drop for WriteBehind {
    fn drop(&mut self) {
        let _ = self.stop();
    }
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

    #[test]
    fn write_behind_writes_every_byte_in_order_and_flush_waits_for_them() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("w.bin");
        let mut w = WriteBehind::new(File::create(&path).unwrap(), 1000, "test-write").unwrap();
        let mut expected = Vec::new();
        // pieces smaller than, equal to and larger than a buffer
        for (i, len) in [1usize, 999, 1000, 2500, 7, 0, 4096]
            .into_iter()
            .enumerate()
        {
            let piece: Vec<u8> = (0..len).map(|j| (i * 31 + j) as u8).collect();
            w.write_all(&piece).unwrap();
            expected.extend(piece);
        }
        w.flush().unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), expected);
        w.write_all(b"tail").unwrap();
        let file = w.into_file().unwrap();
        expected.extend(b"tail");
        assert_eq!(file.metadata().unwrap().len(), expected.len() as u64);
        assert_eq!(std::fs::read(&path).unwrap(), expected);
    }

    #[test]
    fn a_failed_write_behind_is_an_error_of_a_later_call() {
        // /dev/full refuses every write with ENOSPC.
        let Ok(full) = File::options().write(true).open("/dev/full") else {
            return;
        };
        let mut w = WriteBehind::new(full, 64, "test-full").unwrap();
        let mut failed = None;
        for _ in 0..100 {
            if let Err(e) = w.write_all(&[7u8; 64]) {
                failed = Some(e);
                break;
            }
        }
        let e = match failed {
            Some(e) => e,
            None => w.flush().unwrap_err(),
        };
        assert_eq!(e.raw_os_error(), Some(28), "{e}");
    }
}
