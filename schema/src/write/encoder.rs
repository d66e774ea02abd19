//! A part's Parquet writer on a thread of its own (`part-encode`).
//!
//! Encoding a row group (gathering its values into pages) and copying it into the part's file
//! buffers are most of a streamed episode's writing thread: for image row groups, four copies
//! of every byte. The [`DatasetWriter`](super::DatasetWriter) hands a row group over in slices
//! of rows, each encoded into the row group's column writers while the caller builds the next
//! slice's arrays, so the two halves run on two cores even for an episode that is one row
//! group. The row group reaches the file when it is ended ([`PartEncoder::end_row_group`]);
//! until then it can be discarded ([`PartEncoder::discard_row_group`]) and the part holds
//! nothing of it. Jobs keep their order (one queue); a failed write is the error of the next
//! call that waits ([`PartEncoder::bytes_written`], [`PartEncoder::finish`]) or that finds
//! the thread gone ([`PartEncoder::write_rows`]), and nothing after it is written.

use std::fs::File;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use arrow::datatypes::SchemaRef;
use arrow::record_batch::RecordBatch;
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_writer::{ArrowColumnWriter, ArrowRowGroupWriterFactory, compute_leaves};
use parquet::errors::ParquetError;
use parquet::file::writer::SerializedFileWriter;

use crate::fsio::WriteBehind;

/// Jobs queued for the encoding thread beyond the one it works on: a few slices (a few MB of
/// images each), so the builder never waits unless the encoder is behind.
const QUEUED_JOBS: usize = 4;

/// Unsynced bytes of a part after which its data is written back to disk in the background:
/// the sync that closes a part of a long recording (about 0.1 s per 100 MB) then mostly
/// overlaps the encoding instead.
const BACKGROUND_SYNC_BYTES: usize = 8 << 20;

enum Job {
    /// The next rows of the row group in progress (started by the first).
    Rows(RecordBatch),
    /// The row group in progress is complete: into the file with it.
    EndRowGroup,
    /// The row group in progress is dropped unwritten.
    Discard,
    /// Answer with the bytes written once every row group before has been.
    BytesWritten(SyncSender<usize>),
}

/// The file writer, so far; what the encoding thread hands back when it ends.
pub(super) type PartFile = SerializedFileWriter<WriteBehind>;

/// The encoding thread's writer and what it did, handed back when the thread ends.
struct Encoded {
    writer: PartFile,
    factory: ArrowRowGroupWriterFactory,
    schema: SchemaRef,
    /// The column writers of the row group in progress, fed a slice of rows at a time.
    row_group: Option<Vec<ArrowColumnWriter>>,
    /// The first failed write; nothing was written after it.
    error: Option<ParquetError>,
    /// A write-back of the part running on a thread of its own, and the bytes written when it
    /// started.
    syncing: Option<(JoinHandle<std::io::Result<()>>, usize)>,
    /// Bytes a finished write-back covered.
    synced: usize,
    /// Whether write-backs are started at all (the part is synced when it closes).
    sync_behind: bool,
}

impl Encoded {
    /// Encodes `batch` into the row group in progress (starting one).
    fn write_rows(&mut self, batch: &RecordBatch) -> Result<(), ParquetError> {
        let writers = match self.row_group.as_mut() {
            Some(writers) => writers,
            None => {
                let index = self.writer.flushed_row_groups().len();
                self.row_group
                    .insert(self.factory.create_column_writers(index)?)
            }
        };
        let mut writers = writers.iter_mut();
        for (field, column) in self.schema.fields().iter().zip(batch.columns()) {
            for leaf in compute_leaves(field.as_ref(), column)? {
                writers
                    .next()
                    .ok_or_else(|| {
                        ParquetError::General("a batch with more columns than the part".into())
                    })?
                    .write(&leaf)?;
            }
        }
        Ok(())
    }

    /// Appends the row group in progress to the file (as `ArrowWriter::flush` does).
    fn end_row_group(&mut self) -> Result<(), ParquetError> {
        let Some(writers) = self.row_group.take() else {
            return Ok(());
        };
        let mut row_group = self.writer.next_row_group()?;
        for writer in writers {
            writer.close()?.append_to_row_group(&mut row_group)?;
        }
        row_group.close()?;
        Ok(())
    }

    /// Starts writing back what the part holds so far when [`BACKGROUND_SYNC_BYTES`] are
    /// unsynced and no write-back is running, so that closing the part only waits for the
    /// last row groups.
    fn sync_behind(&mut self) {
        if !self.sync_behind {
            return;
        }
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

/// A part's Parquet writer, writing on its own thread; see the module docs.
pub(super) struct PartEncoder {
    jobs: Option<SyncSender<Job>>,
    thread: Option<JoinHandle<Encoded>>,
}

impl PartEncoder {
    /// Starts the thread for `writer` (a new one, nothing buffered in it) of batches of
    /// `schema`, writing back in the background when `sync_behind` (for a part that is synced
    /// when it closes); `Err` when it cannot be started (the writer is then dropped).
    pub(super) fn new(
        writer: ArrowWriter<WriteBehind>,
        schema: SchemaRef,
        sync_behind: bool,
    ) -> std::io::Result<Self> {
        let (writer, factory) = writer
            .into_serialized_writer()
            .map_err(std::io::Error::other)?;
        let (jobs, queue) = sync_channel(QUEUED_JOBS);
        let state = Encoded {
            writer,
            factory,
            schema,
            row_group: None,
            error: None,
            syncing: None,
            synced: 0,
            sync_behind,
        };
        let thread = std::thread::Builder::new()
            .name("part-encode".into())
            .spawn(move || encode(state, queue))?;
        Ok(Self {
            jobs: Some(jobs),
            thread: Some(thread),
        })
    }

    /// Queues `job` (waits while the queue is full).
    fn send(&mut self, job: Job) -> Result<(), ParquetError> {
        let sent = self
            .jobs
            .as_ref()
            .is_some_and(|jobs| jobs.send(job).is_ok());
        if sent {
            return Ok(());
        }
        // The thread is gone: it stopped at an error (or panicked), which is the answer.
        Err(self.finish_writing().err().unwrap_or_else(gone))
    }

    /// Queues `batch` as the next rows of the part's row group in progress.
    pub(super) fn write_rows(&mut self, batch: RecordBatch) -> Result<(), ParquetError> {
        self.send(Job::Rows(batch))
    }

    /// Ends the row group in progress: it goes into the part's file.
    pub(super) fn end_row_group(&mut self) -> Result<(), ParquetError> {
        self.send(Job::EndRowGroup)
    }

    /// Drops the row group in progress unwritten.
    pub(super) fn discard_row_group(&mut self) -> Result<(), ParquetError> {
        self.send(Job::Discard)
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
    /// the first failed write. A row group still in progress is not written.
    pub(super) fn finish(mut self) -> Result<PartFile, ParquetError> {
        self.finish_writing()
    }

    /// Ends the queue, joins the thread and its write-back: the writer, or why it stopped.
    fn finish_writing(&mut self) -> Result<PartFile, ParquetError> {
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

/// The thread: encode slices of rows, write each row group, start write-backs, answer size
/// questions.
fn encode(mut state: Encoded, queue: Receiver<Job>) -> Encoded {
    for job in queue {
        let done = match job {
            Job::Rows(batch) => state.write_rows(&batch),
            Job::EndRowGroup => state.end_row_group().map(|()| state.sync_behind()),
            Job::Discard => {
                state.row_group = None;
                Ok(())
            }
            Job::BytesWritten(answer) => {
                let _ = answer.send(state.writer.bytes_written());
                Ok(())
            }
        };
        if let Err(e) = done {
            state.error = Some(e);
            break;
        }
    }
    state
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use arrow::array::{Array, ArrayRef, BinaryArray};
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
        PartEncoder::new(
            ArrowWriter::try_new(out, schema.clone(), None).unwrap(),
            schema,
            true,
        )
        .unwrap()
    }

    #[test]
    fn row_groups_are_written_in_order_and_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.parquet");
        let mut part = encoder(File::create(&path).unwrap());
        // row groups of 3 (two slices), 1 and 5 rows, and one discarded
        for slices in [&[2, 1][..], &[1], &[5]] {
            for &rows in slices {
                part.write_rows(batch(rows, 1000)).unwrap();
            }
            part.end_row_group().unwrap();
        }
        part.write_rows(batch(7, 1000)).unwrap();
        part.discard_row_group().unwrap();
        // 8 distinct values of 1000 bytes within their row groups
        assert!(part.bytes_written().unwrap() > 8000);
        part.finish().unwrap().close().unwrap();
        let (groups, firsts) = read_back(&path);
        assert_eq!(groups, [3, 1, 5]);
        // the rows in order: each batch's value byte is its row number within its batch
        assert_eq!(firsts, [0, 1, 0, 0, 0, 1, 2, 3, 4]);
    }

    /// The row group sizes of the part at `path`, and its values' first bytes in order.
    fn read_back(path: &std::path::Path) -> (Vec<i64>, Vec<u8>) {
        let file = File::open(path).unwrap();
        let builder =
            parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file).unwrap();
        let groups = builder
            .metadata()
            .row_groups()
            .iter()
            .map(|g| g.num_rows())
            .collect();
        let mut firsts = Vec::new();
        for b in builder.build().unwrap() {
            let b = b.unwrap();
            let column = b.column(0).as_any().downcast_ref::<BinaryArray>().unwrap();
            firsts.extend((0..column.len()).map(|i| column.value(i)[0]));
        }
        (groups, firsts)
    }

    #[test]
    fn many_row_groups_keep_their_order() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.parquet");
        let mut part = encoder(File::create(&path).unwrap());
        // 25 row groups of 1..=25 rows in 1-3 slices, with discarded ones between some of them
        let mut expected = Vec::new();
        for g in 1..=25_usize {
            if g % 7 == 0 {
                part.write_rows(batch(3, 10)).unwrap();
                part.discard_row_group().unwrap();
            }
            let (mut left, mut first) = (g, 0);
            while left > 0 {
                let n = left.min(1 + g % 3);
                // a slice's value byte is its row's number within the row group
                let values = (first..first + n).map(|i| vec![i as u8; 10_000]);
                let column: ArrayRef = Arc::new(BinaryArray::from_iter_values(values));
                let b = RecordBatch::try_new(batch(1, 1).schema(), vec![column]).unwrap();
                part.write_rows(b).unwrap();
                (left, first) = (left - n, first + n);
            }
            part.end_row_group().unwrap();
            expected.extend((0..g).map(|i| i as u8));
        }
        part.bytes_written().unwrap();
        // ending nothing writes nothing
        part.end_row_group().unwrap();
        part.finish().unwrap().close().unwrap();
        let (groups, firsts) = read_back(&path);
        assert_eq!(groups, (1..=25).collect::<Vec<i64>>());
        assert_eq!(firsts, expected);
    }

    #[test]
    fn a_failed_slice_before_a_discard_is_found_by_bytes_written() {
        let dir = tempfile::tempdir().unwrap();
        let mut part = encoder(File::create(dir.path().join("p.parquet")).unwrap());
        part.write_rows(batch(2, 10)).unwrap();
        part.end_row_group().unwrap();
        // a batch of another type cannot be encoded into the part's binary column; the row
        // group it starts is discarded, whether or not the encoder has reached it by then
        let wrong: ArrayRef = Arc::new(arrow::array::Int64Array::from(vec![1, 2]));
        let schema = Schema::new(vec![Field::new("b", DataType::Int64, false)]);
        let wrong = RecordBatch::try_new(Arc::new(schema), vec![wrong]).unwrap();
        let mut errors = Vec::new();
        for _ in 0..3 {
            errors.extend(part.write_rows(wrong.clone()).err());
        }
        errors.extend(part.discard_row_group().err());
        // bytes_written fails in any case; the first call that found the thread stopped
        // carries the encoder's own error (so it did not panic)
        errors.push(part.bytes_written().unwrap_err());
        let first = errors[0].to_string();
        assert!(first.contains("Incompatible type"), "{first}");
        assert!(part.finish().is_err());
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
            let written = part
                .write_rows(batch(4, 100_000))
                .and_then(|()| part.end_row_group());
            if let Err(e) = written {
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
