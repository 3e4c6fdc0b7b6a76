//! `dropj-recorder`: recording and replay as a first-class service, the way rosbag2 is for
//! ROS 2. Records any set of key expressions to MCAP (profile `ros2`, `ros2msg` schemas from
//! `dropj-protocol`, `cdr` messages, zstd/lz4/none chunks, indexes and summary), counts messages
//! lost before the recorder from per-publisher sequence numbers, flushes at a bounded interval
//! (a SIGKILL loses at most that), splits by size, duration or command, and plays bags back.
//!
//! This library is bus-free and tested without a bus:
//! - [`engine`] — the recording engine.
//! - [`play`] — the playback plan (filter, remap, offset, timing).
//!
//! The binary adds the rest, the same shape as every dropj service: `src/cli.rs` (the command
//! line), `src/serve.rs` (the bus loops: subscribers, control queryable, publishers) and a thin
//! `src/main.rs`. The MCAP writer/reader and the episode dataset live in `dropj-dataset`.

pub mod engine;
pub mod play;
