//! Reading an `.rrd` back: which recordings it holds and, per recording, the entities with
//! their row counts. Used to report what a session wrote and to check files in tests.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufReader;
use std::path::Path;

use rerun::StoreKind;
use rerun::external::re_log_encoding::DecoderApp;
use rerun::log::{Chunk, LogMsg};

use crate::error::{Error, RerunError, Result};

/// Rows logged to one entity.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EntityRows {
    /// Rows on a timeline.
    pub temporal: usize,
    /// Static rows (logged once, for all times).
    pub static_rows: usize,
}

/// One recording of an `.rrd` file.
#[derive(Debug, Clone, Default)]
pub struct RecordingSummary {
    /// The recording's id (one per episode).
    pub recording_id: String,
    /// The application it belongs to ([`crate::APPLICATION_ID`] for tracekit's).
    pub application_id: String,
    /// Entity path (without the leading `/`) to its rows.
    pub entities: BTreeMap<String, EntityRows>,
}

/// What an `.rrd` file holds.
#[derive(Debug, Clone, Default)]
pub struct RrdSummary {
    /// Data recordings, in the order they first appear.
    pub recordings: Vec<RecordingSummary>,
    /// Number of blueprint stores.
    pub blueprints: usize,
    /// Whether a blueprint activation command is present (the layout is applied on open).
    pub blueprint_activated: bool,
}

impl RrdSummary {
    /// Decodes the whole file at `path`.
    pub fn read(path: &Path) -> Result<RrdSummary> {
        let decode_err = |source: RerunError| Error::Decode {
            path: path.to_path_buf(),
            source,
        };
        let file = File::open(path).map_err(|e| Error::io("opening", path, e))?;
        let mut summary = RrdSummary::default();
        let mut blueprints = std::collections::BTreeSet::new();
        for msg in DecoderApp::decode_lazy(BufReader::new(file)) {
            let msg = msg.map_err(|e| decode_err(Box::new(e)))?;
            match msg {
                LogMsg::SetStoreInfo(info) => {
                    let id = &info.info.store_id;
                    match id.kind() {
                        StoreKind::Blueprint => {
                            blueprints.insert(id.recording_id().to_string());
                        }
                        StoreKind::Recording => {
                            summary.recording_mut(
                                &id.recording_id().to_string(),
                                &id.application_id().to_string(),
                            );
                        }
                    }
                }
                LogMsg::ArrowMsg(store_id, arrow) => {
                    if store_id.kind() != StoreKind::Recording {
                        continue;
                    }
                    let chunk =
                        Chunk::from_arrow_msg(&arrow).map_err(|e| decode_err(Box::new(e)))?;
                    let recording = summary.recording_mut(
                        &store_id.recording_id().to_string(),
                        &store_id.application_id().to_string(),
                    );
                    let path = chunk.entity_path().to_string();
                    let path = path.trim_start_matches('/').to_string();
                    let rows = recording.entities.entry(path).or_default();
                    if chunk.is_static() {
                        rows.static_rows += chunk.num_rows();
                    } else {
                        rows.temporal += chunk.num_rows();
                    }
                }
                LogMsg::BlueprintActivationCommand(_) => summary.blueprint_activated = true,
            }
        }
        summary.blueprints = blueprints.len();
        Ok(summary)
    }

    fn recording_mut(&mut self, recording_id: &str, application_id: &str) -> &mut RecordingSummary {
        let index = match self
            .recordings
            .iter()
            .position(|r| r.recording_id == recording_id)
        {
            Some(i) => i,
            None => {
                self.recordings.push(RecordingSummary {
                    recording_id: recording_id.to_string(),
                    application_id: application_id.to_string(),
                    entities: BTreeMap::new(),
                });
                self.recordings.len() - 1
            }
        };
        &mut self.recordings[index]
    }
}
