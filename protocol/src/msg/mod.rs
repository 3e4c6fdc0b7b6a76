//! Message types, grouped by conversation. Every field documents its unit and range. Each type is
//! laid out exactly as its ROS 2 message so that CDR bytes match what ROS 2 writes.

pub mod diag;
pub mod feedback;
pub mod recorder;
pub mod reward;
pub mod sim;
pub mod std_msgs;
pub mod world_model;

pub use diag::{Ping, ServiceStatus};
pub use feedback::{FeedbackLabel, LabelBatch, LabelKind, LabelSegment, LabelsRequest};
pub use recorder::{RecorderCommand, RecorderCommandKind, RecorderState};
pub use reward::{LabelRecheck, RewardModelVersion};
pub use sim::{CarAction, CarTelemetry, EpisodeEvent, EpisodeEventKind};
pub use std_msgs::{Header, Image, Time};
pub use world_model::{
    WmDecode, WmDecodeReply, WmDreamReset, WmDreamState, WmDreamStep, WmEncode, WmEncodeReply,
    WmModelVersion,
};

/// Implements [`crate::Message`] for a type with its ROS 2 name, `.msg` text and dependencies.
#[macro_export]
macro_rules! impl_message {
    ($ty:ty, $name:literal, $def:expr $(, deps = [$($dep:ty),* $(,)?])?) => {
        impl $crate::Message for $ty {
            const TYPE_NAME: &'static str = $name;
            const DEFINITION: &'static str = $def;
            fn dependencies() -> Vec<(&'static str, &'static str)> {
                #[allow(unused_mut)]
                let mut out: Vec<(&'static str, &'static str)> = Vec::new();
                $($(
                    for d in <$dep as $crate::Message>::dependencies()
                        .into_iter()
                        .chain(std::iter::once((<$dep as $crate::Message>::TYPE_NAME, <$dep as $crate::Message>::DEFINITION)))
                    {
                        if !out.iter().any(|(n, _)| *n == d.0) {
                            out.push(d);
                        }
                    }
                )*)?
                out
            }
        }
    };
}
