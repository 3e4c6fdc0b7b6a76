//! The topic table: which message type travels on which topic of which service, and whether a
//! message may be dropped under congestion.
//!
//! **Rule:** messages that must not be lost (labels, recordings, commands, episode boundaries)
//! use [`Reliability::MustNotLose`] — the publisher blocks rather than drop (Zenoh
//! `CongestionControl::Block`). Real-time streams (frames, telemetry at 50 Hz) use
//! [`Reliability::MayDrop`]: a late frame is worthless, so it is dropped rather than delay the
//! next (Zenoh `CongestionControl::Drop`). The rule is written next to each topic below.

use crate::Message;
use std::marker::PhantomData;

/// Delivery rule of a topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reliability {
    /// Block the publisher rather than drop (labels, commands, recordings, episode events).
    MustNotLose,
    /// Drop under congestion (real-time frames and telemetry).
    MayDrop,
}

/// A typed topic: its name (the last key chunk) and its delivery rule.
#[derive(Debug)]
pub struct Topic<M> {
    /// Last chunk of the key expression.
    pub name: &'static str,
    /// Delivery rule.
    pub reliability: Reliability,
    _msg: PhantomData<fn() -> M>,
}

impl<M> Clone for Topic<M> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<M> Copy for Topic<M> {}

impl<M: Message> Topic<M> {
    /// A topic definition (used by the tables below).
    pub const fn new(name: &'static str, reliability: Reliability) -> Self {
        Topic {
            name,
            reliability,
            _msg: PhantomData,
        }
    }
    /// The untyped description of this topic.
    pub fn info(&self) -> TopicInfo {
        TopicInfo {
            name: self.name,
            type_name: M::TYPE_NAME,
            reliability: self.reliability,
        }
    }
}

/// An untyped topic description, for validation and tooling.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopicInfo {
    /// Last chunk of the key expression.
    pub name: &'static str,
    /// ROS 2 type name of its messages.
    pub type_name: &'static str,
    /// Delivery rule.
    pub reliability: Reliability,
}

/// Topics of the diagnostic `ping` service.
pub mod ping {
    use super::*;
    use crate::msg::{Ping, ServiceStatus};
    /// Probes sent by a prober. Must not lose: a lost ping would read as a latency outlier.
    pub const PING: Topic<Ping> = Topic::new("ping", Reliability::MustNotLose);
    /// Echoes sent back by a responder. Must not lose, as above.
    pub const PONG: Topic<Ping> = Topic::new("pong", Reliability::MustNotLose);
    /// Periodic health report. May drop: the next one follows.
    pub const HEALTH: Topic<ServiceStatus> = Topic::new("health", Reliability::MayDrop);
}

/// Topics of the `simulator` service (per instance).
pub mod sim {
    use super::*;
    use crate::msg::{CarAction, CarTelemetry, EpisodeEvent, Image};
    /// Observation frames (`rgb8`), 50 Hz in real-time mode. May drop: real-time.
    pub const OBS: Topic<Image> = Topic::new("obs", Reliability::MayDrop);
    /// Large view for people (e.g. 512×512). May drop: real-time.
    pub const VIEW: Topic<Image> = Topic::new("view", Reliability::MayDrop);
    /// Car state after each step. May drop in real time; recorders subscribe with Block.
    pub const TELEMETRY: Topic<CarTelemetry> = Topic::new("telemetry", Reliability::MayDrop);
    /// Episode start/end. Must not lose: episodes are cut by these.
    pub const EPISODE: Topic<EpisodeEvent> = Topic::new("episode", Reliability::MustNotLose);
    /// Actions to apply (the latest is held). Must not lose: commands.
    pub const ACTION: Topic<CarAction> = Topic::new("action", Reliability::MustNotLose);
    /// Lockstep queryable (`SimReset` → `SimResetReply`), last key chunk. Queries are replied
    /// to exactly once; a lost reply is a timeout at the caller.
    pub const RESET: &str = "reset";
    /// Lockstep queryable (`SimStep` → `SimStepReply`), last key chunk.
    pub const STEP: &str = "step";
}

/// Topics of the `recorder` service (per instance).
pub mod recorder {
    use super::*;
    use crate::msg::{RecorderCommand, RecorderState};
    /// Queryable taking [`RecorderCommand`]s (start / stop / split / status), answered with a
    /// [`RecorderState`]. Must not lose: commands.
    pub const CONTROL: Topic<RecorderCommand> = Topic::new("control", Reliability::MustNotLose);
    /// The recorder's state, published on every change and once a second. May drop: the next
    /// one follows.
    pub const STATE: Topic<RecorderState> = Topic::new("state", Reliability::MayDrop);
}

/// Topics of the `world-model` service (per instance): queryables answering one request with
/// one reply (a refused request gets an error reply), and the model-version announcement.
pub mod world_model {
    use super::*;
    use crate::msg::{WmDecode, WmDreamReset, WmDreamStep, WmEncode, WmModelVersion};
    /// Queryable: [`WmEncode`] → `WmEncodeReply`. Must not lose: a request/reply pair.
    pub const ENCODE: Topic<WmEncode> = Topic::new("encode", Reliability::MustNotLose);
    /// Queryable: [`WmDecode`] → `WmDecodeReply`. Must not lose, as above.
    pub const DECODE: Topic<WmDecode> = Topic::new("decode", Reliability::MustNotLose);
    /// Queryable: [`WmDreamReset`] → `WmDreamState` (creates or replaces a session). Must not
    /// lose, as above.
    pub const DREAM_RESET: Topic<WmDreamReset> =
        Topic::new("dream-reset", Reliability::MustNotLose);
    /// Queryable: [`WmDreamStep`] → `WmDreamState`; steps that arrive together are batched.
    /// Must not lose, as above.
    pub const DREAM_STEP: Topic<WmDreamStep> = Topic::new("dream-step", Reliability::MustNotLose);
    /// Which weights are served (content hash, config, metrics), on start and periodically.
    /// Must not lose: other processes load the same weights in-process by it.
    pub const MODEL_VERSION: Topic<WmModelVersion> =
        Topic::new("model-version", Reliability::MustNotLose);
}

/// Topics of the `feedback-broker` service (per instance): committed labels out.
pub mod feedback {
    use super::*;
    use crate::msg::{FeedbackLabel, LabelsRequest};
    /// Every committed label, published once after its commit. Must not lose: a label is a
    /// person's time.
    pub const LABELS: Topic<FeedbackLabel> = Topic::new("labels", Reliability::MustNotLose);
    /// Queryable: [`LabelsRequest`] → `LabelBatch`, a page of committed labels in `label_id`
    /// order (the whole set, read again at any time, e.g. by a reward trainer at start). Must
    /// not lose: a request/reply pair.
    pub const LABELS_ALL: Topic<LabelsRequest> = Topic::new("labels-all", Reliability::MustNotLose);
    /// The most labels the broker puts in one `LabelBatch` (a preference label of k = 20 rows of
    /// 547 values per side is about 88 KB).
    pub const LABELS_PAGE_MAX: u32 = 64;
}

/// Topics of the `reward-trainer` service (per instance).
pub mod reward {
    use super::*;
    use crate::msg::{LabelRecheck, RewardModelVersion};
    /// The reward model trained last (content hash, labels, held-out figures), after every
    /// retraining and periodically. Must not lose: MPC and the broker load the same weights by it.
    pub const MODEL_VERSION: Topic<RewardModelVersion> =
        Topic::new("reward-model-version", Reliability::MustNotLose);
    /// Answers the ensemble disputes, sent back to the broker to be asked again. Must not
    /// lose: each is a label in doubt.
    pub const RECHECK: Topic<LabelRecheck> = Topic::new("recheck", Reliability::MustNotLose);
}

/// Topics of the `mpc` controller (per instance). It drives a simulator instance named on its
/// command line: that simulator's `obs` and `episode` in, its `action` out.
pub mod mpc {
    use super::*;
    use crate::msg::Image;
    /// The best candidate's dream: its predicted frames z_0 … z_H decoded, stacked top to
    /// bottom in one `rgb8` image. May drop: a viewer wants the latest.
    pub const DREAM: Topic<Image> = Topic::new("dream", Reliability::MayDrop);
}

/// What a kind of service publishes and subscribes to, for `dropj validate`.
#[derive(Debug, Clone)]
pub struct ServiceDef {
    /// Service kind, as in group files.
    pub name: &'static str,
    /// Default binary that runs it.
    pub binary: &'static str,
    /// Topics it publishes.
    pub outputs: Vec<TopicInfo>,
    /// Inputs it reads, by local name.
    pub inputs: Vec<TopicInfo>,
}

/// Every service kind the launcher knows.
pub fn services() -> Vec<ServiceDef> {
    vec![
        ServiceDef {
            name: "ping",
            binary: "dropj-ping",
            outputs: vec![ping::PING.info(), ping::PONG.info(), ping::HEALTH.info()],
            inputs: vec![ping::PING.info(), ping::PONG.info()],
        },
        ServiceDef {
            name: "simulator",
            binary: "dropj-simulator",
            outputs: vec![
                sim::OBS.info(),
                sim::VIEW.info(),
                sim::TELEMETRY.info(),
                sim::EPISODE.info(),
            ],
            inputs: vec![sim::ACTION.info()],
        },
        ServiceDef {
            name: "recorder",
            binary: "dropj-recorder",
            outputs: vec![recorder::STATE.info()],
            inputs: vec![recorder::CONTROL.info()],
        },
        ServiceDef {
            name: "world-model",
            binary: "dropj-world-model",
            outputs: vec![world_model::MODEL_VERSION.info()],
            inputs: vec![
                world_model::ENCODE.info(),
                world_model::DECODE.info(),
                world_model::DREAM_RESET.info(),
                world_model::DREAM_STEP.info(),
            ],
        },
        ServiceDef {
            name: "feedback-broker",
            binary: "dropj-feedback",
            outputs: vec![feedback::LABELS.info()],
            inputs: vec![feedback::LABELS_ALL.info(), reward::RECHECK.info()],
        },
        // The ROS 2 bridge's keys come from its mapping file (it stands where a simulator or a
        // controller would be), so it has no fixed topics of its own.
        ServiceDef {
            name: "ros2-bridge",
            binary: "dropj-ros2-bridge",
            outputs: vec![],
            inputs: vec![],
        },
        // The controller's inputs and action key belong to the simulator it drives
        // (`--sim-instance`), so only its dream is its own.
        ServiceDef {
            name: "mpc",
            binary: "dropj-mpc",
            outputs: vec![mpc::DREAM.info()],
            inputs: vec![],
        },
        ServiceDef {
            name: "reward-trainer",
            binary: "dropj-reward",
            outputs: vec![reward::MODEL_VERSION.info(), reward::RECHECK.info()],
            inputs: vec![feedback::LABELS.info(), feedback::LABELS_ALL.info()],
        },
    ]
}

/// The service definition of a kind, if known.
pub fn service(name: &str) -> Option<ServiceDef> {
    services().into_iter().find(|s| s.name == name)
}
