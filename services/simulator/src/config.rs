//! `SimConfig`: every tunable of the car envs, with units and defaults, loadable from TOML.
//! The defaults are the paper's environments; the obstacle env's hidden assists of the original
//! are here as explicit options, all off by default.

use serde::{Deserialize, Serialize};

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
    /// Parses TOML.
    pub fn from_toml(text: &str) -> Result<SimConfig, toml::de::Error> {
        toml::from_str(text)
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
}
