//! `dropj-protocol`: every message, topic, key expression and encoding of dropj, defined once.
//!
//! - [`msg`] — the message types. Each is a plain serde struct laid out exactly as its ROS 2
//!   message (`dropj_msgs/msg/*` from `protocol/ros/dropj_msgs/msg/*.msg`, or a standard one such
//!   as `sensor_msgs/msg/Image`), and implements [`Message`], which carries the ROS 2 type name
//!   and the `.msg` definition text (the source of MCAP `ros2msg` schemas).
//! - [`codec`] — the one [`encode`] and the one [`decode`]: CDR (OMG XCDR1, little endian) behind
//!   the 4-byte encapsulation header, exactly what ROS 2 puts on the wire and in bags. Decoding is
//!   strict and returns a typed [`DecodeError`]; it never panics.
//! - [`keys`] — key-expression builders: `dropj/<group>/<service>/<instance>/<topic>`.
//! - [`envelope`] — the Zenoh attachment carried by every sample: protocol version and
//!   per-publisher sequence number, so receivers detect version skew and lost messages.
//! - [`topics`] — the topic table: which message type travels on which topic, and whether it
//!   may be dropped under congestion (real-time frames) or must not be lost (labels, commands,
//!   recordings).
//! - [`schema`] — the registry of every message type, and a parser of `.msg` texts used by the
//!   drift test that keeps the texts in step with the Rust types.
//!
//! This crate does no I/O and knows nothing of Zenoh sessions: the `dropj-bus` crate does.

pub mod codec;
pub mod envelope;
pub mod keys;
pub mod msg;
pub mod schema;
pub mod topics;

pub use codec::{DecodeError, EncodeError, decode, encode};
pub use envelope::{Envelope, EnvelopeError, PROTOCOL_VERSION};

/// A message type of the protocol: a serde struct laid out as its ROS 2 message.
pub trait Message: serde::Serialize + serde::de::DeserializeOwned + Send + Sync + 'static {
    /// ROS 2 type name, e.g. `dropj_msgs/msg/CarAction` or `sensor_msgs/msg/Image`.
    const TYPE_NAME: &'static str;
    /// The `.msg` text of this type alone (without its dependencies).
    const DEFINITION: &'static str;
    /// Type names and `.msg` texts of every message type this one uses, depth first, each once.
    fn dependencies() -> Vec<(&'static str, &'static str)> {
        Vec::new()
    }
    /// The full ROS 2 schema text as MCAP (`ros2msg` encoding) and rosbag2 expect: this type's
    /// definition, then each dependency after a line of 80 `=` and a `MSG: <type>` line.
    fn schema_text() -> String {
        schema::compose_schema_text(Self::DEFINITION, &Self::dependencies())
    }
}
