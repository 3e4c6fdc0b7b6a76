//! `dropj-dataset`: MCAP is dropj's one dataset format. This crate writes recordings
//! ([`BagWriter`]: profile `ros2`, `ros2msg` schemas from `dropj-protocol`, `cdr` messages,
//! zstd/lz4/none chunks with message indexes and a summary), reads them ([`BagReader`],
//! [`BagInfo`]), salvages files cut short by a crash ([`recover`]) and reads a set of recordings
//! as episodes of (frame, action, info) for learning ([`Dataset`], [`Episode`]).
//!
//! What it deliberately does not do: talk to the bus (the recorder service in
//! `services/recorder` does), or decide when to split files (the recorder's policy).
//!
//! Recording conventions (shared with the simulator and the world model):
//! simulator topics `/dropj/<group>/simulator/<instance>/{obs,telemetry,episode}`; per env `i`,
//! `Image.header.frame_id = "env<i>"` and `CarTelemetry.env_index = i`; the obs and telemetry of
//! one step share `header.stamp`; telemetry of step `k` carries the action that produced obs `k`.

mod episodes;
mod reader;
mod writer;

pub use episodes::{Dataset, Episode, EpisodeRef, SkippedEpisode};
pub use reader::{
    BagInfo, BagReader, ChannelInfo, Messages, ReadFilter, RecordedMessage, RecoverReport,
    TopicInfo, human_bytes, recover,
};
pub use writer::{
    BagSummary, BagWriter, Compression, DROPS_METADATA_NAME, METADATA_NAME, WriteOptions,
};

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Why a recording could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// The file system refused.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The MCAP library refused (corrupt file, unknown compression, ...).
    #[error("{}: MCAP error: {source}", path.display())]
    Mcap {
        /// The file.
        path: PathBuf,
        /// What the mcap crate said.
        source: mcap::McapError,
    },
    /// The file has no summary: it was not finished (the recorder crashed or was killed).
    #[error("{}: no MCAP summary (the recording was not finished); run `dropj bag recover {}` to rewrite it", path.display(), path.display())]
    NoSummary {
        /// The file.
        path: PathBuf,
    },
    /// A message could not be encoded.
    #[error("cannot encode a message for {topic}: {reason}")]
    Encode {
        /// Topic.
        topic: String,
        /// Why.
        reason: String,
    },
    /// A message in the file does not decode as its schema says.
    #[error("{}: message on {topic} at log time {log_time_ns} ns does not decode: {reason}", path.display())]
    Decode {
        /// The file.
        path: PathBuf,
        /// Topic.
        topic: String,
        /// Log time of the message, ns.
        log_time_ns: u64,
        /// Decoder's reason.
        reason: String,
    },
    /// The file is readable but does not hold what was asked for.
    #[error("{}: {reason}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

impl DatasetError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        DatasetError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
    pub(crate) fn mcap(path: &Path, source: mcap::McapError) -> Self {
        DatasetError::Mcap {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// Counts gaps in per-publisher sequence numbers, per topic: a jump from `s` to `s + 1 + g`
/// counts `g` lost messages. A sequence number at or below the last one means the publisher
/// restarted (counted in [`SeqTracker::restarts`], not as loss).
#[derive(Debug, Clone, Default)]
pub struct SeqTracker {
    topics: BTreeMap<String, TopicSeq>,
}

#[derive(Debug, Clone, Copy, Default)]
struct TopicSeq {
    last: u64,
    gaps: u64,
    restarts: u64,
}

impl SeqTracker {
    /// Records that a message with sequence number `seq` arrived on `topic`; returns the number
    /// of messages lost just before it.
    pub fn observe(&mut self, topic: &str, seq: u64) -> u64 {
        match self.topics.get_mut(topic) {
            None => {
                self.topics.insert(
                    topic.to_string(),
                    TopicSeq {
                        last: seq,
                        gaps: 0,
                        restarts: 0,
                    },
                );
                0
            }
            Some(t) => {
                let lost = if seq > t.last {
                    seq - t.last - 1
                } else {
                    t.restarts += 1;
                    0
                };
                t.gaps += lost;
                t.last = seq;
                lost
            }
        }
    }

    /// Lost messages per topic (every observed topic, 0 included).
    pub fn gaps(&self) -> BTreeMap<String, u64> {
        self.topics
            .iter()
            .map(|(k, v)| (k.clone(), v.gaps))
            .collect()
    }

    /// Lost messages over all topics.
    pub fn total_gaps(&self) -> u64 {
        self.topics.values().map(|t| t.gaps).sum()
    }

    /// Publisher restarts per topic (sequence numbers going backwards).
    pub fn restarts(&self) -> BTreeMap<String, u64> {
        self.topics
            .iter()
            .map(|(k, v)| (k.clone(), v.restarts))
            .collect()
    }

    /// The gaps as a `dropj.drops` metadata record.
    pub fn gaps_metadata(&self) -> BTreeMap<String, String> {
        self.topics
            .iter()
            .map(|(k, v)| (k.clone(), v.gaps.to_string()))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seq_tracker_counts_gaps_and_restarts_per_topic() {
        let mut t = SeqTracker::default();
        for s in [0, 1, 2, 5, 6] {
            t.observe("/a", s);
        }
        assert_eq!(t.observe("/b", 10), 0);
        assert_eq!(t.observe("/b", 12), 1);
        assert_eq!(t.observe("/a", 0), 0); // restart
        assert_eq!(t.gaps()["/a"], 2);
        assert_eq!(t.gaps()["/b"], 1);
        assert_eq!(t.total_gaps(), 3);
        assert_eq!(t.restarts()["/a"], 1);
    }
}
