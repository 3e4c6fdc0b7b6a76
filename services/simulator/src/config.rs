//! `SimConfig`: every tunable of the car envs, with units and defaults, loadable from TOML.
//! The defaults are the paper's environments; the obstacle env's hidden assists of the original
//! are here as explicit options, all off by default. [`SimConfig::validate`] refuses values
//! outside the range the envs work in (a negative `dt_secs` gave NaN speeds, `0` froze the car,
//! a huge chuckhole count hung `reset`), naming the field, the value and the allowed range;
//! [`SimConfig::from_toml`] and `CarEnv::reset` both run it.

use serde::{Deserialize, Serialize};
use std::fmt::Display;
use std::ops::RangeInclusive;

/// Which environment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum EnvKind {
    /// Car Racing (CR): 84×84 observations after crop and resize.
    #[default]
    Cr,
    /// Obstacle Car Racing, chuckholes only (`chuckc`): 128×128.
    OcrChuck,
    /// Obstacle Car Racing, chuckholes and scripted cars (`chuckccar`): 128×128.
    OcrCars,
}

impl EnvKind {
    /// Versioned env id. A behaviour change bumps the version.
    pub fn env_id(self) -> &'static str {
        match self {
            EnvKind::Cr => "CarRacing-dropj-v1",
            EnvKind::OcrChuck => "ObstCarRacing-chuck-dropj-v1",
            EnvKind::OcrCars => "ObstCarRacing-cars-dropj-v1",
        }
    }
    /// Observation side, px (square frames).
    pub fn obs_size(self) -> u32 {
        match self {
            EnvKind::Cr => 84,
            _ => 128,
        }
    }
    /// True for the obstacle envs.
    pub fn is_obstacle(self) -> bool {
        !matches!(self, EnvKind::Cr)
    }
    /// Parses `cr`, `ocr-chuck`, `ocr-cars`.
    pub fn parse(s: &str) -> Option<EnvKind> {
        match s {
            "cr" => Some(EnvKind::Cr),
            "ocr-chuck" => Some(EnvKind::OcrChuck),
            "ocr-cars" => Some(EnvKind::OcrCars),
            _ => None,
        }
    }
}

/// The whole configuration of one env.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// Which env.
    pub kind: EnvKind,
    /// Steps after which an episode is truncated (1000 = 20 s at 50 Hz).
    pub max_episode_steps: u32,
    /// Simulated seconds per step; one physics step per env step, no frame skip.
    pub dt_secs: f32,
    /// Rapier solver iterations per physics step.
    pub solver_iterations: usize,
    /// Reward of a step that reaches a new tile while on road.
    pub tile_reward: f32,
    /// Reward of a step off-road (grass or kerb) or out of the playfield.
    pub off_road_reward: f32,
    /// End the episode (terminated, `LapComplete`) when every tile is visited. Off in the paper.
    pub stop_on_lap: bool,
    /// Render observation frames (off: `step` returns an empty frame, for physics-only work).
    pub render_obs: bool,
    /// Chuckholes (obstacle envs).
    pub chuckholes: ChuckholeConfig,
    /// Scripted cars (`ocr-cars`).
    pub npcs: NpcConfig,
    /// Hidden assists of the original obstacle env (reproduction aid, off by default).
    pub assists: Assists,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            kind: EnvKind::Cr,
            max_episode_steps: 1000,
            dt_secs: 1.0 / 50.0,
            solver_iterations: 1,
            tile_reward: 10.0,
            off_road_reward: -1.0,
            stop_on_lap: false,
            render_obs: true,
            chuckholes: ChuckholeConfig::default(),
            npcs: NpcConfig::default(),
            assists: Assists::default(),
        }
    }
}

impl SimConfig {
    /// Defaults for `kind`.
    pub fn for_kind(kind: EnvKind) -> SimConfig {
        SimConfig {
            kind,
            ..Default::default()
        }
    }
    /// Parses TOML and checks the ranges ([`SimConfig::validate`]).
    pub fn from_toml(text: &str) -> Result<SimConfig, ConfigError> {
        let cfg: SimConfig = toml::from_str(text)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Every field outside its allowed range, all of them at once (not only the first).
    pub fn validate(&self) -> Result<(), ConfigError> {
        let mut p = Problems::default();
        p.check(
            "max_episode_steps",
            self.max_episode_steps,
            LIMITS.max_episode_steps,
        );
        p.check("dt_secs", self.dt_secs, LIMITS.dt_secs);
        p.check(
            "solver_iterations",
            self.solver_iterations,
            LIMITS.solver_iterations,
        );
        p.check("tile_reward", self.tile_reward, LIMITS.reward);
        p.check("off_road_reward", self.off_road_reward, LIMITS.reward);
        let c = &self.chuckholes;
        p.check("chuckholes.count", c.count, LIMITS.chuckhole_count);
        p.check("chuckholes.radius", c.radius, LIMITS.chuckhole_radius);
        p.check("chuckholes.slowdown", c.slowdown, LIMITS.factor);
        p.check(
            "chuckholes.exclude_first_tiles",
            c.exclude_first_tiles,
            LIMITS.tiles,
        );
        p.check(
            "chuckholes.exclude_last_tiles",
            c.exclude_last_tiles,
            LIMITS.tiles,
        );
        p.check("chuckholes.min_tile_gap", c.min_tile_gap, LIMITS.tiles);
        p.check("chuckholes.forward_offset", c.forward_offset, LIMITS.offset);
        p.check("chuckholes.max_draws", c.max_draws, LIMITS.max_draws);
        p.check(
            "chuckholes.passed_distance",
            c.passed_distance,
            LIMITS.distance,
        );
        let n = &self.npcs;
        p.check("npcs.count", n.count, LIMITS.npc_count);
        p.check("npcs.target_speed", n.target_speed, LIMITS.speed);
        p.check("npcs.agent_near_tiles", n.agent_near_tiles, LIMITS.tiles);
        p.check("npcs.blocked_tiles", n.blocked_tiles, LIMITS.tiles);
        p.check("npcs.passed_distance", n.passed_distance, LIMITS.distance);
        if p.0.is_empty() {
            Ok(())
        } else {
            Err(ConfigError::OutOfRange(p.0))
        }
    }
}

/// A field of a [`SimConfig`] outside its allowed range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field} = {value} is out of range (allowed: {allowed})")]
pub struct RangeError {
    /// The field's path in the TOML file, e.g. `chuckholes.count`.
    pub field: &'static str,
    /// The value given.
    pub value: String,
    /// The allowed range, with its unit.
    pub allowed: String,
}

/// Why a [`SimConfig`] was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// Not TOML, an unknown field or a value of the wrong type.
    #[error("{0}")]
    Parse(#[from] toml::de::Error),
    /// One or more fields outside their ranges (every one is listed).
    #[error("{}", .0.iter().map(ToString::to_string).collect::<Vec<_>>().join("; "))]
    OutOfRange(Vec<RangeError>),
}

/// An allowed range and its unit, for the message.
struct Limit<T> {
    range: RangeInclusive<T>,
    unit: &'static str,
}

const fn limit<T>(lo: T, hi: T, unit: &'static str) -> Limit<T> {
    Limit {
        range: RangeInclusive::new(lo, hi),
        unit,
    }
}

/// The ranges [`SimConfig::validate`] allows. Wide enough for every experiment we know of,
/// narrow enough that physics stays finite and `reset` stays fast (placement draws at most
/// `chuckholes.count × chuckholes.max_draws` tiles; every NPC is a rigid body).
struct Limits {
    max_episode_steps: Limit<u32>,
    dt_secs: Limit<f32>,
    solver_iterations: Limit<usize>,
    reward: Limit<f32>,
    chuckhole_count: Limit<usize>,
    chuckhole_radius: Limit<f32>,
    factor: Limit<f32>,
    tiles: Limit<usize>,
    offset: Limit<f32>,
    max_draws: Limit<usize>,
    distance: Limit<f32>,
    npc_count: Limit<usize>,
    speed: Limit<f32>,
}

const LIMITS: Limits = Limits {
    max_episode_steps: limit(1, 10_000_000, "steps"),
    dt_secs: limit(0.001, 0.1, "s"),
    solver_iterations: limit(1, 100, ""),
    reward: limit(-1e6, 1e6, ""),
    chuckhole_count: limit(0, 1000, ""),
    chuckhole_radius: limit(0.01, 20.0, "world units"),
    factor: limit(0.0, 1.0, ""),
    tiles: limit(0, 1000, "tiles"),
    offset: limit(-20.0, 20.0, "world units"),
    max_draws: limit(1, 10_000, ""),
    distance: limit(0.0, 1000.0, "world units"),
    npc_count: limit(0, 50, ""),
    speed: limit(0.0, 100.0, "units/s"),
};

/// The problems found so far.
#[derive(Default)]
struct Problems(Vec<RangeError>);

impl Problems {
    /// Records `field` when `value` is outside `limit` (NaN is outside every range).
    fn check<T: PartialOrd + Display>(&mut self, field: &'static str, value: T, limit: Limit<T>) {
        if !limit.range.contains(&value) {
            let unit = if limit.unit.is_empty() {
                String::new()
            } else {
                format!(" {}", limit.unit)
            };
            self.0.push(RangeError {
                field,
                value: value.to_string(),
                allowed: format!("{} to {}{unit}", limit.range.start(), limit.range.end()),
            });
        }
    }
}

/// Chuckholes of the obstacle envs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ChuckholeConfig {
    /// How many.
    pub count: usize,
    /// Radius, world units.
    pub radius: f32,
    /// Factor on the hull's linear velocity per step while a wheel touches one.
    pub slowdown: f32,
    /// Tiles excluded after the start (the first N tiles).
    pub exclude_first_tiles: usize,
    /// Tiles excluded before the start (the last N tiles).
    pub exclude_last_tiles: usize,
    /// Tiles excluded on each side of a placed chuckhole.
    pub min_tile_gap: usize,
    /// Offset along the road from the tile's centre-line point, world units.
    pub forward_offset: f32,
    /// Draws per chuckhole before the last drawn tile is used anyway.
    pub max_draws: usize,
    /// Hull distance at which a chuckhole counts as passed, world units.
    pub passed_distance: f32,
}

impl Default for ChuckholeConfig {
    fn default() -> Self {
        ChuckholeConfig {
            count: 20,
            radius: 1.2,
            slowdown: 0.6,
            exclude_first_tiles: 20,
            exclude_last_tiles: 2,
            min_tile_gap: 7,
            forward_offset: 1.75,
            max_draws: 100,
            passed_distance: 20.0,
        }
    }
}

/// Scripted cars of `ocr-cars`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NpcConfig {
    /// Scripted cars besides the agent.
    pub count: usize,
    /// Target speed of `follow_tile_policy`, units/s.
    pub target_speed: f32,
    /// An NPC moves when the agent is within this many tiles on either side.
    pub agent_near_tiles: usize,
    /// An NPC stops when another is 1..=this many tiles in front.
    pub blocked_tiles: usize,
    /// Hull distance at which a car counts as passed, world units.
    pub passed_distance: f32,
    /// NPC wheels always use grass friction (a quirk of the original: tile contacts were
    /// recorded for the agent only).
    pub grass_friction_quirk: bool,
}

impl Default for NpcConfig {
    fn default() -> Self {
        NpcConfig {
            count: 11,
            target_speed: 15.0,
            agent_near_tiles: 13,
            blocked_tiles: 4,
            passed_distance: 20.0,
            grass_friction_quirk: true,
        }
    }
}

/// The original obstacle env's hidden overrides of the agent car, on in its MPC evaluation.
/// All off by default; turn them on only to reproduce the paper's obstacle numbers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct Assists {
    /// `INITIAL_ACC`: the first 50 steps ignore the action and apply (0, 0.3, 0).
    pub initial_acc: bool,
    /// `RECOVER`: an autopilot drives back when the hull is > 8 units from the centre line.
    pub recover: bool,
    /// `CONTROL_SPEED`: gas cut above 40 units/s, otherwise the gas is applied twice per step.
    pub control_speed: bool,
}

impl Assists {
    /// All three on (the original's evaluation setting).
    pub fn all() -> Assists {
        Assists {
            initial_acc: true,
            recover: true,
            control_speed: true,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_round_trip_and_partial_files() {
        let c = SimConfig::for_kind(EnvKind::OcrCars);
        let text = toml::to_string(&c).expect("serialise");
        assert_eq!(SimConfig::from_toml(&text).expect("parse"), c);
        let partial = SimConfig::from_toml("kind = \"ocr-chuck\"\n[assists]\nrecover = true\n")
            .expect("parse");
        assert_eq!(partial.kind, EnvKind::OcrChuck);
        assert!(partial.assists.recover && !partial.assists.initial_acc);
        assert_eq!(partial.max_episode_steps, 1000);
        assert!(SimConfig::from_toml("bogus = 1").is_err());
    }

    #[test]
    fn defaults_of_every_kind_are_in_range() {
        for kind in [EnvKind::Cr, EnvKind::OcrChuck, EnvKind::OcrCars] {
            assert_eq!(SimConfig::for_kind(kind).validate(), Ok(()));
        }
    }

    /// The refusal of one TOML text, as the person reads it.
    fn refusal(text: &str) -> String {
        match SimConfig::from_toml(text) {
            Ok(c) => panic!("{text:?} was accepted: {c:?}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn out_of_range_values_are_refused_with_field_value_and_range() {
        assert_eq!(
            refusal("dt_secs = -1.0"),
            "dt_secs = -1 is out of range (allowed: 0.001 to 0.1 s)"
        );
        assert_eq!(
            refusal("dt_secs = 0.0"),
            "dt_secs = 0 is out of range (allowed: 0.001 to 0.1 s)"
        );
        assert_eq!(
            refusal("dt_secs = nan"),
            "dt_secs = NaN is out of range (allowed: 0.001 to 0.1 s)"
        );
        assert_eq!(
            refusal("[chuckholes]\ncount = 100000000"),
            "chuckholes.count = 100000000 is out of range (allowed: 0 to 1000)"
        );
        assert_eq!(
            refusal("max_episode_steps = 0"),
            "max_episode_steps = 0 is out of range (allowed: 1 to 10000000 steps)"
        );
        assert!(refusal("[npcs]\ncount = 1000").starts_with("npcs.count = 1000 "));
        assert!(refusal("[chuckholes]\nslowdown = 1.5").starts_with("chuckholes.slowdown = 1.5 "));
        assert!(refusal("tile_reward = inf").starts_with("tile_reward = inf "));
    }

    #[test]
    fn every_problem_is_listed_not_only_the_first() {
        let err = SimConfig::from_toml("dt_secs = 0.0\nsolver_iterations = 0\n[npcs]\ncount = 99")
            .expect_err("three problems");
        let ConfigError::OutOfRange(problems) = &err else {
            panic!("not a range error: {err}");
        };
        let fields: Vec<_> = problems.iter().map(|p| p.field).collect();
        assert_eq!(fields, ["dt_secs", "solver_iterations", "npcs.count"]);
        assert_eq!(err.to_string().matches("out of range").count(), 3);
    }

    #[test]
    fn the_edges_of_each_range_are_allowed() {
        let mut c = SimConfig {
            dt_secs: 0.1,
            max_episode_steps: 1,
            ..SimConfig::default()
        };
        c.chuckholes.count = 1000;
        c.chuckholes.slowdown = 0.0;
        c.npcs.count = 50;
        assert_eq!(c.validate(), Ok(()));
        c.dt_secs = 0.001;
        c.chuckholes.slowdown = 1.0;
        assert_eq!(c.validate(), Ok(()));
    }
}
