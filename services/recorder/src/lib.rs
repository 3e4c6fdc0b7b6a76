//! `dropj-recorder`: recording and replay as a first-class service, the way rosbag2 is for
//! ROS 2. Records any set of key expressions to MCAP (profile `ros2`, `ros2msg` schemas from
//! `dropj-protocol`, `cdr` messages, zstd/lz4/none chunks, indexes and summary), counts messages
//! lost before the recorder from per-publisher sequence numbers, flushes at a bounded interval
//! (a SIGKILL loses at most that), splits by size, duration or command, and plays bags back.
//!
//! - [`engine`] — the recording engine, bus-free and tested without a bus.
//! - [`play`] — the playback plan (filter, remap, offset, timing), bus-free.
//! - [`cli`] — `dropj-recorder record | bag {record, info, play, recover}`.
//! - [`service`] — the thin bus-facing loops.
//!
//! The MCAP writer/reader and the episode dataset live in `dropj-dataset`.

pub mod cli;
pub mod engine;
pub mod play;
pub mod service;
