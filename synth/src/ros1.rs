//! ROS 1 bags of the same episodes (the same topics and messages as the MCAP layout, built by
//! [`RosSink`]), written with the converter's bag writer (the `rosbags` library).

use std::path::{Path, PathBuf};

use tracekit_convert::{Message, TimedMessage};

use crate::error::{Error, Result};
use crate::mcap_sink::{MessageOut, RosSink};

/// One episode as `episode_NNNN.bag`: its messages are collected, then written through a
/// temporary name.
pub type BagSink = RosSink<BagOut>;

impl BagSink {
    /// Starts the bag `path` (written under a temporary name when it is finished).
    pub fn create(path: &Path) -> Result<BagSink> {
        Ok(RosSink::new(BagOut {
            path: path.to_path_buf(),
            messages: Vec::new(),
        }))
    }
}

/// The messages of a bag being collected.
pub struct BagOut {
    path: PathBuf,
    messages: Vec<TimedMessage>,
}

impl MessageOut for BagOut {
    fn put(&mut self, topic: &str, time_ns: i64, message: Message) -> Result<()> {
        self.messages.push(TimedMessage {
            topic: topic.to_string(),
            log_time_ns: time_ns,
            message,
        });
        Ok(())
    }

    fn close(&mut self) -> Result<()> {
        let tmp = tracekit_schema::fsio::temp_path(&self.path);
        let _ = std::fs::remove_file(&tmp);
        let result = tracekit_convert::write_ros1_bag(&tmp, &self.messages);
        if let Err(source) = result {
            let _ = std::fs::remove_file(&tmp);
            return Err(Error::Convert {
                path: self.path.clone(),
                source: Box::new(source),
            });
        }
        self.messages.clear();
        Ok(tracekit_schema::fsio::commit(&tmp, &self.path)?)
    }
}
