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
/// [`WriteBehind::direct`] skips the page cache as well.
///
/// [`Write::flush`] returns once everything written has reached the file; a failed write is
/// returned by the next `write` or `flush` (or [`WriteBehind::into_file`]). Dropping it
/// waits for the writes in flight and drops the file.
pub struct WriteBehind {
    buffer: Block,
    capacity: usize,
    /// The same file, for [`WriteBehind::get_ref`] (a background sync, its metadata).
    file: File,
    /// Full buffers to the thread; `None` once it ended.
    full: Option<std::sync::mpsc::SyncSender<Block>>,
    /// Buffers the thread wrote, back for reuse.
    emptied: std::sync::mpsc::Receiver<Block>,
    /// Buffers sent and not yet back.
    in_flight: usize,
    /// Where the next buffer starts in the file.
    offset: u64,
    /// Bytes the thread wrote past the page cache.
    direct_bytes: std::sync::Arc<std::sync::atomic::AtomicU64>,
    thread: Option<std::thread::JoinHandle<std::io::Result<()>>>,
}

/// Buffers on their way to a [`WriteBehind`]'s thread at most, by default: a Parquet writer
/// hands over a whole row group (16 MiB of images) at once, and the encoding of the next one
/// should not wait for the kernel to take the last.
const WRITE_BEHIND_BUFFERS: usize = 20;

/// What direct I/O needs aligned: buffer addresses, file offsets and lengths (the logical
/// block size of every common file system and disk is this or a divisor of it).
const DIRECT_ALIGN: usize = 4096;

/// A write buffer whose bytes start at the alignment direct I/O needs for the file offset
/// they go to: an over-allocated `Vec` and an offset into it, reused from write to write.
struct Block {
    mem: Vec<u8>,
    start: usize,
    len: usize,
}

impl Block {
    fn new(capacity: usize, offset: u64) -> Self {
        let mut block = Self {
            mem: vec![0; capacity + DIRECT_ALIGN],
            start: 0,
            len: 0,
        };
        block.reset(offset);
        block
    }

    /// Empty, its bytes to start at `offset` of the file: at an address with the same
    /// remainder, so that the page-aligned parts of the file are page-aligned in memory.
    fn reset(&mut self, offset: u64) {
        let aligned = self.mem.as_ptr().align_offset(DIRECT_ALIGN);
        self.start = aligned + (offset % DIRECT_ALIGN as u64) as usize;
        if self.start >= DIRECT_ALIGN {
            self.start -= DIRECT_ALIGN;
        }
        self.len = 0;
    }

    fn room(&self) -> usize {
        self.mem.len() - DIRECT_ALIGN - self.len
    }

    fn push(&mut self, data: &[u8]) {
        let at = self.start + self.len;
        self.mem[at..at + data.len()].copy_from_slice(data);
        self.len += data.len();
    }

    fn data(&self) -> &[u8] {
        &self.mem[self.start..self.start + self.len]
    }
}

impl WriteBehind {
    /// `file`, written through buffers of `capacity` bytes on a thread named `name`, up to 20
    /// of them on their way.
    pub fn new(file: File, capacity: usize, name: &str) -> std::io::Result<Self> {
        Self::spawn(file, capacity, WRITE_BEHIND_BUFFERS, name, false)
    }

    /// [`WriteBehind::new`] with at most `buffers` full buffers on their way.
    pub fn with_buffers(
        file: File,
        capacity: usize,
        buffers: usize,
        name: &str,
    ) -> std::io::Result<Self> {
        Self::spawn(file, capacity, buffers, name, false)
    }

    /// [`WriteBehind::new`] for a large file that is synced when complete (a dataset part, a
    /// shard): whole buffers go to the disk directly (`O_DIRECT`), past the page cache, where
    /// the file system allows it; the rest (the last, partial buffer) the usual way.
    ///
    /// The data has to reach the disk before the file is renamed into place anyway. Written
    /// through the page cache it is first copied into freshly allocated cache pages, the
    /// costliest part of writing on some machines (in virtual machines that hand free memory
    /// back to the host, every new page is a fault there): a 140 MB part took 0.06-0.46 s to
    /// copy into the cache, 0.12-0.16 s with its sync, and 0.11-0.12 s written directly. The
    /// file's pages are not left in the cache either. `capacity` should be a multiple of 4096;
    /// `file` must not be opened to append (direct writes go to the offsets written so far).
    pub fn direct(file: File, capacity: usize, name: &str) -> std::io::Result<Self> {
        Self::spawn(file, capacity, WRITE_BEHIND_BUFFERS, name, true)
    }

    fn spawn(
        file: File,
        capacity: usize,
        buffers: usize,
        name: &str,
        direct: bool,
    ) -> std::io::Result<Self> {
        use std::io::Seek;
        let mut out = file.try_clone()?;
        // Where the writes begin (a pipe has no position: it is never written directly).
        let position = out.stream_position();
        let offset = *position.as_ref().unwrap_or(&0);
        let mut direct = match position {
            Ok(_) if direct => open_direct(&file),
            _ => None,
        };
        let capacity = capacity.max(1);
        let (full, incoming) = std::sync::mpsc::sync_channel::<Block>(buffers.max(1));
        let (give_back, emptied) = std::sync::mpsc::channel();
        let direct_bytes = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
        let counted = std::sync::Arc::clone(&direct_bytes);
        let thread = std::thread::Builder::new().name(name.into()).spawn(
            move || -> std::io::Result<()> {
                let mut at = offset;
                // Whether direct writes went by the file's cursor since it was last moved.
                let mut passed = false;
                for buffer in incoming {
                    let data = buffer.data();
                    if write_direct(&mut direct, data, at)? {
                        passed = true;
                        counted.fetch_add(data.len() as u64, std::sync::atomic::Ordering::Relaxed);
                    } else {
                        if std::mem::take(&mut passed) {
                            out.seek(std::io::SeekFrom::Start(at))?;
                        }
                        out.write_all(data)?;
                    }
                    at += data.len() as u64;
                    if give_back.send(buffer).is_err() {
                        break;
                    }
                }
                if passed {
                    out.seek(std::io::SeekFrom::Start(at))?;
                }
                Ok(())
            },
        )?;
        Ok(Self {
            buffer: Block::new(capacity, offset),
            capacity,
            file,
            full: Some(full),
            emptied,
            in_flight: 0,
            offset,
            direct_bytes,
            thread: Some(thread),
        })
    }

    /// Bytes written past the page cache so far ([`WriteBehind::direct`]; after a flush, all of
    /// them).
    pub fn direct_bytes(&self) -> u64 {
        self.direct_bytes.load(std::sync::atomic::Ordering::Relaxed)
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
        if self.buffer.len == 0 {
            return Ok(());
        }
        self.offset += self.buffer.len as u64;
        let next = match self.emptied.try_recv() {
            Ok(mut reused) => {
                self.in_flight -= 1;
                reused.reset(self.offset);
                reused
            }
            Err(_) => Block::new(self.capacity, self.offset),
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

/// A second handle on `file` that writes past the page cache (`O_DIRECT`), when the system
/// supports it (Linux; regular files only). Its writes must be aligned to [`DIRECT_ALIGN`] in
/// memory, in the file and in length.
fn open_direct(file: &File) -> Option<File> {
    #[cfg(target_os = "linux")]
    {
        use std::os::fd::AsRawFd;
        use std::os::unix::fs::OpenOptionsExt;
        if !file.metadata().ok()?.is_file() {
            return None;
        }
        File::options()
            .write(true)
            .custom_flags(libc::O_DIRECT)
            .open(format!("/proc/self/fd/{}", file.as_raw_fd()))
            .ok()
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = file;
        None
    }
}

/// Writes `data` at `offset` through the direct handle when both are aligned; `false` when it
/// is not written (no handle, not aligned). A file system that refuses direct writes after
/// all (`EINVAL`) loses the handle, and the write is left to the caller.
fn write_direct(direct: &mut Option<File>, data: &[u8], offset: u64) -> std::io::Result<bool> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileExt;
        let Some(handle) = direct.as_ref() else {
            return Ok(false);
        };
        let align = DIRECT_ALIGN as u64;
        if data.is_empty()
            || !offset.is_multiple_of(align)
            || !data.len().is_multiple_of(DIRECT_ALIGN)
            || data.as_ptr().align_offset(DIRECT_ALIGN) != 0
        {
            return Ok(false);
        }
        match handle.write_all_at(data, offset) {
            Ok(()) => Ok(true),
            Err(e) if e.raw_os_error() == Some(libc::EINVAL) => {
                *direct = None;
                Ok(false)
            }
            Err(e) => Err(e),
        }
    }
    #[cfg(not(unix))]
    {
        let _ = (direct, data, offset);
        Ok(false)
    }
}

impl Write for WriteBehind {
    fn write(&mut self, data: &[u8]) -> std::io::Result<usize> {
        let n = data.len().min(self.buffer.room());
        self.buffer.push(&data[..n]);
        if self.buffer.len == self.capacity {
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
    fn direct_writes_keep_every_byte_in_order_at_any_alignment() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.bin");
        let capacity = 2 * DIRECT_ALIGN;
        let mut w =
            WriteBehind::direct(File::create(&path).unwrap(), capacity, "test-direct").unwrap();
        // Whole buffers from offset 0 go direct; a flush mid-way leaves the next buffers off
        // the alignment, so they go through the page cache, at the right offsets.
        let mut expected = Vec::new();
        for (i, len) in [3 * capacity, 1, 5000, 2 * capacity, 8188]
            .into_iter()
            .enumerate()
        {
            let piece: Vec<u8> = (0..len).map(|j| (i * 17 + j * 7) as u8).collect();
            w.write_all(&piece).unwrap();
            expected.extend(piece);
            if i == 1 {
                w.flush().unwrap();
            }
        }
        w.flush().unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), expected);
        // Where the file system takes direct writes (a probe handle opens), the first three
        // buffers went that way, and only they.
        if open_direct(&File::options().write(true).open(&path).unwrap()).is_some() {
            assert_eq!(w.direct_bytes(), 3 * capacity as u64);
        }
        w.write_all(b"tail").unwrap();
        let mut file = w.into_file().unwrap();
        expected.extend(b"tail");
        // The cursor is at the end, as after plain writes.
        file.write_all(b"!").unwrap();
        expected.push(b'!');
        assert_eq!(std::fs::read(&path).unwrap(), expected);
    }

    #[test]
    fn a_direct_writer_starts_at_the_files_cursor() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.bin");
        let mut file = File::create(&path).unwrap();
        file.write_all(b"head").unwrap();
        let mut w = WriteBehind::direct(file, DIRECT_ALIGN, "test-direct").unwrap();
        let body: Vec<u8> = (0..3 * DIRECT_ALIGN).map(|j| j as u8).collect();
        w.write_all(&body).unwrap();
        w.flush().unwrap();
        let mut expected = b"head".to_vec();
        expected.extend(body);
        assert_eq!(std::fs::read(&path).unwrap(), expected);
        // None of its buffers starts at an aligned offset.
        assert_eq!(w.direct_bytes(), 0);
    }

    #[test]
    fn blocks_align_their_bytes_like_the_file_offset() {
        for offset in [0u64, 1, 4095, 4096, 4097, 1 << 20] {
            let mut block = Block::new(DIRECT_ALIGN, offset);
            block.push(&[1, 2, 3]);
            let address = block.data().as_ptr() as u64;
            assert_eq!(address % DIRECT_ALIGN as u64, offset % DIRECT_ALIGN as u64);
            assert_eq!(block.room(), DIRECT_ALIGN - 3);
        }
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
