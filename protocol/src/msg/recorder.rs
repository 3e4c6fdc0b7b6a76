//! Recorder control: commands (start / stop / split / status) sent as queries to a recorder's
//! `control` key, and the recorder's state (the reply, also published on its `state` topic).
//! The recording itself (MCAP writing, splitting, drop accounting) lives in `dropj-recorder`.

use super::std_msgs::Header;
use serde::{Deserialize, Serialize};

/// The commands of [`RecorderCommand`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum RecorderCommandKind {
    /// Report the state, change nothing.
    Status = 0,
    /// Start recording into a new file (no-op when recording).
    Start = 1,
    /// Finish the current file and stop recording.
    Stop = 2,
    /// Finish the current file and continue in a new one.
    Split = 3,
}

/// `dropj_msgs/msg/RecorderCommand`: a command to a recorder.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RecorderCommand {
    /// 0 = status, 1 = start, 2 = stop, 3 = split (see [`RecorderCommandKind`]).
    pub command: u8,
    /// Optional label for the file started by start or split.
    pub label: String,
}

impl RecorderCommand {
    /// A command without label.
    pub fn new(kind: RecorderCommandKind) -> Self {
        RecorderCommand {
            command: kind as u8,
            label: String::new(),
        }
    }

    /// The command, or `None` for an unknown value.
    pub fn kind(&self) -> Option<RecorderCommandKind> {
        match self.command {
            0 => Some(RecorderCommandKind::Status),
            1 => Some(RecorderCommandKind::Start),
            2 => Some(RecorderCommandKind::Stop),
            3 => Some(RecorderCommandKind::Split),
            _ => None,
        }
    }
}

crate::impl_message!(
    RecorderCommand,
    "dropj_msgs/msg/RecorderCommand",
    include_str!("../../ros/dropj_msgs/msg/RecorderCommand.msg")
);

/// `dropj_msgs/msg/RecorderState`: what a recorder is doing.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RecorderState {
    /// Wall-clock stamp of the report.
    pub header: Header,
    /// True while messages are being written.
    pub recording: bool,
    /// File being written (empty when stopped).
    pub file: String,
    /// Files finished so far by this process.
    pub files_finished: u32,
    /// Messages written to the current file.
    pub file_messages: u64,
    /// Messages written by this process in total.
    pub total_messages: u64,
    /// Bytes of the current file on disk so far.
    pub file_bytes: u64,
    /// Messages lost before the recorder (sequence gaps), total.
    pub drops: u64,
    /// Samples not recorded (unknown type, other protocol version, arrived while stopped).
    pub skipped: u64,
    /// Outcome of the command (empty when published periodically).
    pub message: String,
}

crate::impl_message!(
    RecorderState,
    "dropj_msgs/msg/RecorderState",
    include_str!("../../ros/dropj_msgs/msg/RecorderState.msg"),
    deps = [Header]
);
