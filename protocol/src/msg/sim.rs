//! Simulator ⇄ controllers: actions, telemetry and episode boundaries. (Frames are
//! `sensor_msgs/Image`, see [`super::std_msgs::Image`].)

use super::std_msgs::Header;
use serde::{Deserialize, Serialize};

/// `dropj_msgs/msg/CarAction`: one control command.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct CarAction {
    /// Steering, unitless, −1..1, +1 = full right.
    pub steer: f32,
    /// Gas pedal, unitless, 0..1.
    pub gas: f32,
    /// Brake pedal, unitless, 0..1 (≥ 0.9 locks the wheels).
    pub brake: f32,
}

crate::impl_message!(
    CarAction,
    "dropj_msgs/msg/CarAction",
    include_str!("../../ros/dropj_msgs/msg/CarAction.msg")
);

/// `dropj_msgs/msg/CarTelemetry`: car state after one step.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CarTelemetry {
    /// Stamp (simulated time in lockstep mode) and frame.
    pub header: Header,
    /// Environment instance index within the simulator process.
    pub env_index: u32,
    /// Step index within the episode, 0 after reset.
    pub step: u32,
    /// Hull x position, world units (playfield ±333.33).
    pub x: f32,
    /// Hull y position, world units.
    pub y: f32,
    /// Hull heading, rad, counter-clockwise positive.
    pub heading_rad: f32,
    /// Norm of the hull's linear velocity, world units per second.
    pub speed_mps: f32,
    /// The action applied on this step.
    pub action: CarAction,
    /// Step reward: −1, 0 or +10.
    pub reward: f32,
    /// True when the car is off-road (grass or kerb) after this step.
    pub off_road: bool,
    /// Track tiles visited so far.
    pub tiles_visited: u32,
    /// Tiles on the track.
    pub tiles_total: u32,
}

crate::impl_message!(
    CarTelemetry,
    "dropj_msgs/msg/CarTelemetry",
    include_str!("../../ros/dropj_msgs/msg/CarTelemetry.msg"),
    deps = [Header, CarAction]
);

/// The kinds of [`EpisodeEvent`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum EpisodeEventKind {
    /// An episode starts (after reset).
    Start = 0,
    /// An episode ended.
    End = 1,
}

/// `dropj_msgs/msg/EpisodeEvent`: the start or the end of an episode. The span between a start
/// and an end of the same `env_index` is one episode of a recording.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeEvent {
    /// Stamp of the event.
    pub header: Header,
    /// 0 = start, 1 = end (see [`EpisodeEventKind`]).
    pub kind: u8,
    /// Environment instance index within the simulator process.
    pub env_index: u32,
    /// Environment id with its version, e.g. `CarRacing-dropj-v1`.
    pub env_id: String,
    /// Seed the episode was reset with.
    pub seed: u64,
    /// Steps taken (0 on start).
    pub steps: u32,
    /// End reason (empty on start): `out_of_playfield`, `lap_complete`, `time_limit`, `aborted`.
    pub end_reason: String,
    /// Sum of step rewards (0 on start).
    pub episode_return: f32,
    /// Off-road steps / steps, 0..1.
    pub grass_rate: f32,
    /// Chuckholes touched / chuckholes passed, 0..1 (0 when none passed).
    pub chuckhole_rate: f32,
    /// Cars hit / cars passed, 0..1 (0 when none passed).
    pub car_rate: f32,
    /// Distinct tiles visited.
    pub tiles_visited: u32,
}

impl EpisodeEvent {
    /// The kind, or `None` for an unknown value.
    pub fn event_kind(&self) -> Option<EpisodeEventKind> {
        match self.kind {
            0 => Some(EpisodeEventKind::Start),
            1 => Some(EpisodeEventKind::End),
            _ => None,
        }
    }
}

crate::impl_message!(
    EpisodeEvent,
    "dropj_msgs/msg/EpisodeEvent",
    include_str!("../../ros/dropj_msgs/msg/EpisodeEvent.msg"),
    deps = [Header]
);

/// `dropj_msgs/msg/SimReset`: lockstep request to start an episode in one env of a simulator.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SimReset {
    /// Environment instance index within the simulator process.
    pub env_index: u32,
    /// Reseed with `seed` when true; otherwise continue the env's seed stream.
    pub has_seed: bool,
    /// Seed of the episode (used when `has_seed`).
    pub seed: u64,
}

crate::impl_message!(
    SimReset,
    "dropj_msgs/msg/SimReset",
    include_str!("../../ros/dropj_msgs/msg/SimReset.msg")
);

/// `dropj_msgs/msg/SimResetReply`: the reset observation (step 0).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SimResetReply {
    /// Environment instance index.
    pub env_index: u32,
    /// Seed the episode was reset with.
    pub seed: u64,
    /// Environment id with its version.
    pub env_id: String,
    /// Observation frame (rgb8).
    pub obs: super::std_msgs::Image,
    /// Car state after the reset.
    pub telemetry: CarTelemetry,
}

crate::impl_message!(
    SimResetReply,
    "dropj_msgs/msg/SimResetReply",
    include_str!("../../ros/dropj_msgs/msg/SimResetReply.msg"),
    deps = [super::std_msgs::Image, CarTelemetry]
);

/// `dropj_msgs/msg/SimStep`: lockstep request to apply one action and advance one step.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct SimStep {
    /// Environment instance index.
    pub env_index: u32,
    /// The action to apply.
    pub action: CarAction,
}

crate::impl_message!(
    SimStep,
    "dropj_msgs/msg/SimStep",
    include_str!("../../ros/dropj_msgs/msg/SimStep.msg"),
    deps = [CarAction]
);

/// `dropj_msgs/msg/SimStepReply`: the outcome of one lockstep step.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SimStepReply {
    /// Environment instance index.
    pub env_index: u32,
    /// Step reward: −1, 0 or +10.
    pub reward: f32,
    /// The task ended (out of the playfield, lap complete).
    pub terminated: bool,
    /// The time limit cut the episode.
    pub truncated: bool,
    /// Empty while the episode goes on, else `out_of_playfield`, `lap_complete`, `time_limit`.
    pub end_reason: String,
    /// A new tile was reached on road.
    pub succ: bool,
    /// Off-road or out of the playfield.
    pub crash: bool,
    /// First touch of a chuckhole.
    pub chuck: bool,
    /// First hit of a scripted car.
    pub car: bool,
    /// Observation after the step (rgb8).
    pub obs: super::std_msgs::Image,
    /// Car state after the step.
    pub telemetry: CarTelemetry,
    /// Episode metrics so far (kind END when the episode ended on this step).
    pub episode: EpisodeEvent,
}

crate::impl_message!(
    SimStepReply,
    "dropj_msgs/msg/SimStepReply",
    include_str!("../../ros/dropj_msgs/msg/SimStepReply.msg"),
    deps = [super::std_msgs::Image, CarTelemetry, EpisodeEvent]
);
