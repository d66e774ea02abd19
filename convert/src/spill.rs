//! The first pass's camera payloads, kept for the second pass in an unnamed temporary file.
//!
//! A recording is read twice (see [`crate::pipeline`]): the first pass plans the episode from
//! the small streams, the second streams the planned steps with their images into the writer.
//! Reading the camera topics a second time would decompress every chunk of a compressed MCAP
//! (or deserialise every image of a bag) again; instead the first pass appends each compressed
//! frame's bytes, in the order it read them, to a temporary file (`std::env::temp_dir()`, so
//! `TMPDIR`; removed by the system when closed, also on a crash), and the second pass reads them
//! back sequentially. Memory stays flat: only the file order (camera, length) of the frames is
//! held, 8 bytes a frame.
//!
//! The spills of all recordings in flight share a budget ([`SPILL_BUDGET_BYTES`]); a recording
//! whose frames do not fit, a recording with raw (unencoded) frames, or a temporary directory
//! that cannot be written falls back to reading the camera topics again, and so does one that
//! rereads as cheaply as a spill would ([`crate::messages::Recording::rereads_cheaply`]: an
//! uncompressed MCAP, where a second read is a copy from the page cache).

use std::fs::File;
use std::io::{self, BufReader, Read, Seek, SeekFrom, Write};
use std::sync::atomic::{AtomicU64, Ordering};

use tracekit_schema::fsio::WriteBehind;

/// The temporary disk space all spills of a process may take together.
pub const SPILL_BUDGET_BYTES: u64 = 8 << 30;

/// Reads of the spill are this large (a few frames each), not one system call per frame.
const READ_BUFFER: usize = 1 << 20;

/// Frames are handed to the spill's writing thread in batches of this many bytes.
const WRITE_BATCH: usize = 1 << 20;

/// Batches on their way to the writing thread at most (so a few MB in memory).
const WRITE_BATCHES: usize = 4;

/// Bytes the live spills hold.
static IN_USE: AtomicU64 = AtomicU64::new(0);

/// Camera payloads in file order, on disk. The writes happen on a thread of their own
/// ([`WriteBehind`]): the kernel's copy into the page cache is the busiest part of a first
/// pass over a compressed MCAP, and overlaps the reading this way.
pub(crate) struct Spill {
    file: File,
    /// Per frame, in the order pushed: its camera and length.
    entries: Vec<(u32, u32)>,
    /// Bytes pushed, reserved from the budget.
    bytes: u64,
    writer: WriteBehind,
}

impl Spill {
    /// A new, empty spill; `None` when no temporary file (or its writing thread) can be made.
    pub(crate) fn new() -> Option<Self> {
        let made = tempfile::tempfile().and_then(|file| {
            let writer =
                WriteBehind::with_buffers(file.try_clone()?, WRITE_BATCH, WRITE_BATCHES, "spill")?;
            Ok((file, writer))
        });
        match made {
            Ok((file, writer)) => Some(Self {
                file,
                entries: Vec::new(),
                bytes: 0,
                writer,
            }),
            Err(e) => {
                tracing::debug!(
                    "no temporary file for the camera frames ({e}): they are read twice"
                );
                None
            }
        }
    }

    /// Append one frame of `camera`. `false` when it does not fit the budget or cannot be
    /// handed to the writer: the spill is then incomplete and must be dropped. (A failed write
    /// is found by [`Spill::finish`].)
    pub(crate) fn push(&mut self, camera: usize, data: &[u8]) -> bool {
        let (Ok(camera), Ok(len)) = (u32::try_from(camera), u32::try_from(data.len())) else {
            return false;
        };
        let n = u64::from(len);
        if IN_USE.fetch_add(n, Ordering::Relaxed) + n > SPILL_BUDGET_BYTES {
            IN_USE.fetch_sub(n, Ordering::Relaxed);
            tracing::debug!("camera frames over the temporary budget: they are read twice");
            return false;
        }
        self.bytes += n;
        self.entries.push((camera, len));
        self.writer.write_all(data).is_ok()
    }

    /// Writes what is left and waits for the writer; `None` (the spill dropped) when a write
    /// failed.
    pub(crate) fn finish(mut self) -> Option<Self> {
        match self.writer.flush() {
            Ok(()) => Some(self),
            Err(e) => {
                tracing::debug!("temporary file for the camera frames: {e}; they are read twice");
                None
            }
        }
    }

    /// Read the frames back, in the order they were pushed (all written first).
    pub(crate) fn replay(&mut self) -> io::Result<Replay<'_>> {
        self.writer.flush()?;
        self.file.seek(SeekFrom::Start(0))?;
        Ok(Replay {
            file: BufReader::with_capacity(READ_BUFFER, &self.file),
            entries: self.entries.iter(),
        })
    }
}

impl Drop for Spill {
    fn drop(&mut self) {
        IN_USE.fetch_sub(self.bytes, Ordering::Relaxed);
    }
}

/// A sequential read of a [`Spill`].
pub(crate) struct Replay<'a> {
    file: BufReader<&'a File>,
    entries: std::slice::Iter<'a, (u32, u32)>,
}

impl Replay<'_> {
    /// The camera of each frame not yet announced, in order.
    pub(crate) fn cameras(&self) -> impl Iterator<Item = usize> + '_ {
        self.entries.clone().map(|&(camera, _)| camera as usize)
    }

    /// The camera and length of the next frame; read it with [`Replay::read`] or pass over it
    /// with [`Replay::skip`] before asking for the next.
    pub(crate) fn next_frame(&mut self) -> Option<(usize, u32)> {
        self.entries
            .next()
            .map(|&(camera, len)| (camera as usize, len))
    }

    /// The bytes of the frame just announced (read into a buffer of exactly its size).
    pub(crate) fn read(&mut self, len: u32) -> io::Result<Vec<u8>> {
        let mut bytes = Vec::with_capacity(len as usize);
        (&mut self.file)
            .take(u64::from(len))
            .read_to_end(&mut bytes)?;
        if bytes.len() != len as usize {
            return Err(io::Error::new(
                io::ErrorKind::UnexpectedEof,
                "the temporary file of camera frames is shorter than what was written",
            ));
        }
        Ok(bytes)
    }

    /// Pass over the frame just announced.
    pub(crate) fn skip(&mut self, len: u32) -> io::Result<()> {
        self.file.seek_relative(i64::from(len))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_come_back_in_order_and_skips_keep_the_position() {
        let mut spill = Spill::new().unwrap();
        let frames: Vec<(usize, Vec<u8>)> = (0..20u8)
            .map(|i| (usize::from(i % 2), vec![i; 1000 + usize::from(i) * 37]))
            .collect();
        for (camera, data) in &frames {
            assert!(spill.push(*camera, data));
        }
        let mut spill = spill.finish().unwrap();
        let mut replay = spill.replay().unwrap();
        let cameras: Vec<usize> = replay.cameras().collect();
        assert_eq!(cameras, frames.iter().map(|(c, _)| *c).collect::<Vec<_>>());
        for (i, (camera, data)) in frames.iter().enumerate() {
            // what is left to announce, this frame first
            assert_eq!(replay.cameras().count(), frames.len() - i);
            let (c, len) = replay.next_frame().unwrap();
            assert_eq!((c, len as usize), (*camera, data.len()));
            if i % 3 == 0 {
                replay.skip(len).unwrap();
            } else {
                assert_eq!(&replay.read(len).unwrap(), data);
            }
        }
        assert!(replay.next_frame().is_none());
        // A second replay starts from the beginning.
        let mut again = spill.replay().unwrap();
        let (_, len) = again.next_frame().unwrap();
        assert_eq!(again.read(len).unwrap(), frames[0].1);
    }

    #[test]
    fn a_replay_writes_the_last_batch_first() {
        let mut spill = Spill::new().unwrap();
        // More than one batch, the last one partial.
        let frames: Vec<Vec<u8>> = (0..40u8).map(|i| vec![i; 60_000]).collect();
        for data in &frames {
            assert!(spill.push(0, data));
        }
        let mut replay = spill.replay().unwrap();
        for data in &frames {
            let (_, len) = replay.next_frame().unwrap();
            assert_eq!(&replay.read(len).unwrap(), data);
        }
        assert!(replay.next_frame().is_none());
    }
}
