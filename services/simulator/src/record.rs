//! Conversion of env steps into the protocol messages of the recording conventions:
//! `sensor_msgs/Image` (rgb8, `frame_id = "env<i>"`), `CarTelemetry` and `EpisodeEvent`, all
//! stamped with the env's simulated clock ([`SimClock`]: ticks since the process's first reset ×
//! 20 ms; a reset and every step are one tick each, so stamps never repeat). No I/O here.

use crate::config::EnvKind;
use crate::env::{EpisodeMetrics, StepInfo};
use crate::render::Frame;
use dropj_env::EndReason;
use dropj_protocol::msg::{
    CarAction, CarTelemetry, EpisodeEvent, EpisodeEventKind, Header, Image, Time,
};

/// Simulated time of one env: ticks × dt.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SimClock {
    /// Ticks so far (resets and steps since the first reset).
    pub ticks: u64,
    /// Nanoseconds per tick (20 ms).
    pub tick_ns: u64,
}

impl SimClock {
    /// A clock with `dt_secs` per tick.
    pub fn new(dt_secs: f32) -> SimClock {
        SimClock {
            ticks: 0,
            tick_ns: (dt_secs as f64 * 1e9).round() as u64,
        }
    }
    /// Advances by one tick and returns the new time, ns.
    pub fn tick(&mut self) -> u64 {
        self.ticks += 1;
        self.now_ns()
    }
    /// The current time, ns.
    pub fn now_ns(&self) -> u64 {
        self.ticks * self.tick_ns
    }
}

/// `env<i>`, the frame id of env `i`'s images.
pub fn frame_id(env_index: u32) -> String {
    format!("env{env_index}")
}

/// An observation frame as a `sensor_msgs/Image` (rgb8).
pub fn image(frame: &Frame, stamp_ns: u64, env_index: u32) -> Image {
    Image {
        header: Header {
            stamp: Time::from_nanos(stamp_ns),
            frame_id: frame_id(env_index),
        },
        height: frame.height,
        width: frame.width,
        encoding: "rgb8".to_string(),
        is_bigendian: 0,
        step: frame.width * 3,
        data: frame.data.clone(),
    }
}

/// Telemetry of step `info.step` (the action that led to it; zeros at step 0).
pub fn telemetry(
    info: &StepInfo,
    reward: f32,
    action: CarAction,
    stamp_ns: u64,
    env_index: u32,
) -> CarTelemetry {
    CarTelemetry {
        header: Header {
            stamp: Time::from_nanos(stamp_ns),
            frame_id: frame_id(env_index),
        },
        env_index,
        step: info.step,
        x: info.x,
        y: info.y,
        heading_rad: info.heading_rad,
        speed_mps: info.speed_mps,
        action,
        reward,
        off_road: info.off_road,
        tiles_visited: info.tiles_visited,
        tiles_total: info.tiles_total,
    }
}

/// The protocol string of an end reason.
pub fn end_reason_str(end: Option<EndReason>) -> &'static str {
    match end {
        Some(EndReason::OutOfPlayfield) => "out_of_playfield",
        Some(EndReason::LapComplete) => "lap_complete",
        Some(EndReason::TimeLimit) => "time_limit",
        None => "aborted",
    }
}

/// The START event of an episode.
pub fn episode_start(kind: EnvKind, seed: u64, stamp_ns: u64, env_index: u32) -> EpisodeEvent {
    EpisodeEvent {
        header: Header {
            stamp: Time::from_nanos(stamp_ns),
            frame_id: frame_id(env_index),
        },
        kind: EpisodeEventKind::Start as u8,
        env_index,
        env_id: kind.env_id().to_string(),
        seed,
        ..Default::default()
    }
}

/// The END event of an episode with its metrics (`end = None` means aborted).
pub fn episode_end(
    kind: EnvKind,
    seed: u64,
    m: &EpisodeMetrics,
    end: Option<EndReason>,
    stamp_ns: u64,
    env_index: u32,
) -> EpisodeEvent {
    EpisodeEvent {
        header: Header {
            stamp: Time::from_nanos(stamp_ns),
            frame_id: frame_id(env_index),
        },
        kind: EpisodeEventKind::End as u8,
        env_index,
        env_id: kind.env_id().to_string(),
        seed,
        steps: m.steps,
        end_reason: end_reason_str(end).to_string(),
        episode_return: m.episode_return,
        grass_rate: m.grass_rate(),
        chuckhole_rate: m.chuckhole_rate(),
        car_rate: m.car_rate(),
        tiles_visited: m.tiles_visited,
    }
}
