//! A part's Parquet writer on a thread of its own (`part-encode`).
//!
//! Encoding a row group (gathering its values into pages) and copying it into the part's file
//! buffers are most of a streamed episode's writing thread: for image row groups, four copies
//! of every byte. The [`DatasetWriter`](super::DatasetWriter) builds the next row group's
//! arrays while this thread encodes and writes the one before, so the two halves run on two
//! cores. Row groups keep their order (one queue); a failed write is the error of the next
//! call that waits ([`PartEncoder::bytes_written`], [`PartEncoder::finish`]) or that finds
//! the thread gone ([`PartEncoder::write`]), and nothing after it is written.

use std::fs::File;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use arrow::record_batch::RecordBatch;
use parquet::arrow::ArrowWriter;
use parquet::errors::ParquetError;

use crate::fsio::WriteBehind;

/// Row groups queued for the encoding thread beyond the one it works on: one, so that at most
/// two (32 MiB of images) wait in memory, and the builder never waits unless the encoder is
/// behind.
const QUEUED_ROW_GROUPS: usize = 1;

/// Unsynced bytes of a part after which its data is written back to disk in the background:
/// the sync that closes a part of a long recording (about 0.1 s per 100 MB) then mostly
/// overlaps the encoding instead.
const BACKGROUND_SYNC_BYTES: usize = 8 << 20;

enum Job {
    RowGroup(RecordBatch),
    /// Answer with the bytes written once every row group before has been.
    BytesWritten(SyncSender<usize>),
}

/// The encoding thread's writer and what it did, handed back when the thread ends.
struct Encoded {
    writer: ArrowWriter<WriteBehind>,
    /// The first failed write; nothing was written after it.
    error: Option<ParquetError>,
    /// A write-back of the part running on a thread of its own, and the bytes written when it
    /// started.
    syncing: Option<(JoinHandle<std::io::Result<()>>, usize)>,
    /// Bytes a finished write-back covered.
    synced: usize,
}

impl Encoded {
    /// Starts writing back what the part holds so far when [`BACKGROUND_SYNC_BYTES`] are
    /// unsynced and no write-back is running, so that closing the part only waits for the
    /// last row groups.
    fn sync_behind(&mut self) {
        if let Some((handle, at)) = self.syncing.take_if(|(handle, _)| handle.is_finished())
            && matches!(handle.join(), Ok(Ok(())))
        {
            self.synced = at;
        }
        let written = self.writer.bytes_written();
        if self.syncing.is_some() || written - self.synced < BACKGROUND_SYNC_BYTES {
            return;
        }
        // A failed clone or write-back only leaves the work to the sync at close.
        let Ok(file) = self.writer.inner().get_ref().try_clone() else {
            return;
        };
        if let Ok(handle) = std::thread::Builder::new()
            .name("part-sync".into())
            .spawn(move || File::sync_data(&file))
        {
            self.syncing = Some((handle, written));
        }
    }

    /// Waits for a running write-back (its failure is left to the sync that closes the part).
    fn wait_sync(&mut self) {
        if let Some((handle, _)) = self.syncing.take() {
            let _ = handle.join();
        }
    }
}

/// A part's [`ArrowWriter`], writing on its own thread; see the module docs.
pub(super) struct PartEncoder {
    jobs: Option<SyncSender<Job>>,
    thread: Option<JoinHandle<Encoded>>,
}

impl PartEncoder {
    /// Starts the thread; `Err` when it cannot be started (the writer is then dropped).
    pub(super) fn new(writer: ArrowWriter<WriteBehind>) -> std::io::Result<Self> {
        let (jobs, queue) = sync_channel(QUEUED_ROW_GROUPS);
        let thread = std::thread::Builder::new()
            .name("part-encode".into())
            .spawn(move || encode(writer, queue))?;
        Ok(Self {
            jobs: Some(jobs),
            thread: Some(thread),
        })
    }

    /// Queues `batch` as the part's next row group (waits while the queue is full).
    pub(super) fn write(&mut self, batch: RecordBatch) -> Result<(), ParquetError> {
        let sent = self
            .jobs
            .as_ref()
            .is_some_and(|jobs| jobs.send(Job::RowGroup(batch)).is_ok());
        if sent {
            return Ok(());
        }
        // The thread is gone: it stopped at an error (or panicked), which is the answer.
        Err(self.finish_writing().err().unwrap_or_else(gone))
    }

    /// The part's size once every queued row group is written, or the first failed write.
    pub(super) fn bytes_written(&mut self) -> Result<usize, ParquetError> {
        let (answer, size) = sync_channel(1);
        let asked = self
            .jobs
            .as_ref()
            .is_some_and(|jobs| jobs.send(Job::BytesWritten(answer)).is_ok());
        match size.recv() {
            Ok(bytes) if asked => Ok(bytes),
            _ => Err(self.finish_writing().err().unwrap_or_else(gone)),
        }
    }

    /// Writes what is queued, waits for the part's write-back and hands the writer back, or
    /// the first failed write.
    pub(super) fn finish(mut self) -> Result<ArrowWriter<WriteBehind>, ParquetError> {
        self.finish_writing()
    }

    /// Ends the queue, joins the thread and its write-back: the writer, or why it stopped.
    fn finish_writing(&mut self) -> Result<ArrowWriter<WriteBehind>, ParquetError> {
        self.jobs = None;
        let mut encoded = self
            .thread
            .take()
            .and_then(|thread| thread.join().ok())
            .ok_or_else(gone)?;
        encoded.wait_sync();
        match encoded.error {
            Some(e) => Err(e),
            None => Ok(encoded.writer),
        }
    }
}

impl Drop for PartEncoder {
    fn drop(&mut self) {
        let _ = self.finish_writing();
    }
}

fn gone() -> ParquetError {
    ParquetError::General("the part's encoding thread stopped".into())
}

/// The thread: write each row group, start write-backs, answer size questions.
fn encode(writer: ArrowWriter<WriteBehind>, queue: Receiver<Job>) -> Encoded {
    let mut state = Encoded {
        writer,
        error: None,
        syncing: None,
        synced: 0,
    };
    for job in queue {
        match job {
            Job::RowGroup(batch) => {
                let written = state
                    .writer
                    .write(&batch)
                    .and_then(|()| state.writer.flush());
                if let Err(e) = written {
                    state.error = Some(e);
                    break;
                }
                state.sync_behind();
            }
            Job::BytesWritten(answer) => {
                let _ = answer.send(state.writer.bytes_written());
            }
        }
    }
    state
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use arrow::array::{ArrayRef, BinaryArray};
    use arrow::datatypes::{DataType, Field, Schema};

    use super::*;

    fn batch(rows: usize, bytes: usize) -> RecordBatch {
        let values: Vec<Vec<u8>> = (0..rows).map(|i| vec![i as u8; bytes]).collect();
        let column: ArrayRef = Arc::new(BinaryArray::from_iter_values(values));
        let schema = Schema::new(vec![Field::new("b", DataType::Binary, false)]);
        RecordBatch::try_new(Arc::new(schema), vec![column]).unwrap()
    }

    fn encoder(file: File) -> PartEncoder {
        let schema = batch(1, 1).schema();
        let out = WriteBehind::new(file, 1 << 16, "test-part-write").unwrap();
        PartEncoder::new(ArrowWriter::try_new(out, schema, None).unwrap()).unwrap()
    }

    #[test]
    fn row_groups_are_written_in_order_and_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.parquet");
        let mut part = encoder(File::create(&path).unwrap());
        for rows in [3, 1, 5] {
            part.write(batch(rows, 1000)).unwrap();
        }
        assert!(part.bytes_written().unwrap() > 9000);
        part.finish().unwrap().close().unwrap();
        let file = File::open(&path).unwrap();
        let reader = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file)
            .unwrap()
            .build()
            .unwrap();
        let rows: Vec<usize> = reader.map(|b| b.unwrap().num_rows()).collect();
        assert_eq!(rows.iter().sum::<usize>(), 9);
    }

    #[test]
    fn a_failed_write_is_the_error_of_a_later_call() {
        // /dev/full refuses every write with ENOSPC.
        let Ok(full) = File::options().write(true).open("/dev/full") else {
            return;
        };
        let mut part = encoder(full);
        let mut failed = None;
        for _ in 0..50 {
            if let Err(e) = part.write(batch(4, 100_000)) {
                failed = Some(e);
                break;
            }
        }
        let e = match failed {
            Some(e) => e,
            None => part.bytes_written().unwrap_err(),
        };
        assert!(e.to_string().contains("No space left"), "{e}");
        // and the writer is not handed back as if nothing happened
        assert!(part.finish().is_err());
    }
}
