//! Diagnostics: round-trip probes and service health.

use super::std_msgs::Header;
use serde::{Deserialize, Serialize};

/// `dropj_msgs/msg/Ping`: a round-trip probe; the responder echoes it back.
#[derive(Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Ping {
    /// Sequence number chosen by the prober.
    pub seq: u64,
    /// Sender's monotonic clock, nanoseconds (sender's own epoch).
    pub sent_ns: u64,
    /// Opaque payload, to measure bandwidth.
    #[serde(with = "serde_bytes")]
    pub payload: Vec<u8>,
}

impl std::fmt::Debug for Ping {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ping")
            .field("seq", &self.seq)
            .field("sent_ns", &self.sent_ns)
            .field("payload", &format_args!("<{} bytes>", self.payload.len()))
            .finish()
    }
}

crate::impl_message!(
    Ping,
    "dropj_msgs/msg/Ping",
    include_str!("../../ros/dropj_msgs/msg/Ping.msg")
);

/// `dropj_msgs/msg/ServiceStatus`: health of one service process.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ServiceStatus {
    /// Stamp of the report.
    pub header: Header,
    /// Service kind, e.g. `simulator`.
    pub service: String,
    /// Instance name within the group, e.g. `sim0`.
    pub instance: String,
    /// Operating-system process id.
    pub pid: u32,
    /// dropj protocol version of this process.
    pub protocol_version: u16,
    /// Seconds since the process started.
    pub uptime_secs: f64,
    /// Messages handled.
    pub received: u64,
    /// Messages dropped because they did not decode.
    pub malformed: u64,
    /// Messages dropped because the sender speaks another protocol version.
    pub version_mismatch: u64,
}

crate::impl_message!(
    ServiceStatus,
    "dropj_msgs/msg/ServiceStatus",
    include_str!("../../ros/dropj_msgs/msg/ServiceStatus.msg"),
    deps = [Header]
);
