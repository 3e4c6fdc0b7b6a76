//! Headless data collection: the scripted driver (or the driver mix of [`crate::mix`]) plays N
//! episodes and every frame, telemetry and episode boundary is written to an MCAP recording through `dropj_dataset::BagWriter`, following
//! the recording conventions (base `dropj/<group>/simulator/<instance>`, topics with a leading
//! `/`, log time = simulated time). The plan and the file name come from the arguments in
//! [`crate::setup`]; the progress bar is in `main.rs`.

use crate::config::{EnvKind, SimConfig};
use crate::driver::{DriverConfig, ScriptedDriver};
use crate::env::{CarEnv, EpisodeMetrics};
use crate::mix::{MixConfig, MixDriver};
use crate::record::{self, SimClock};
use dropj_dataset::{BagSummary, BagWriter, WriteOptions};
use dropj_env::Env;
use dropj_protocol::msg::CarAction;
use std::collections::BTreeMap;
use std::path::Path;

/// Which driver plays the episodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DriverKind {
    /// The scripted driver alone (one random stream over all episodes).
    #[default]
    Scripted,
    /// The driver mix: the scripted driver with seeded behaviours and grass excursions,
    /// seeded per episode.
    Mix,
}

impl DriverKind {
    /// `scripted` or `mix`.
    pub fn parse(s: &str) -> Option<DriverKind> {
        match s {
            "scripted" => Some(DriverKind::Scripted),
            "mix" => Some(DriverKind::Mix),
            _ => None,
        }
    }

    /// The name `parse` reads.
    pub fn name(self) -> &'static str {
        match self {
            DriverKind::Scripted => "scripted",
            DriverKind::Mix => "mix",
        }
    }
}

/// What to collect.
#[derive(Debug, Clone)]
pub struct CollectPlan {
    /// Env configuration.
    pub sim: SimConfig,
    /// Which driver.
    pub driver_kind: DriverKind,
    /// Scripted-driver configuration (the `scripted` driver).
    pub driver: DriverConfig,
    /// Driver-mix configuration (the `mix` driver).
    pub mix: MixConfig,
    /// Episodes to play.
    pub episodes: u32,
    /// Seed of the first episode; episode k uses `seed + k`.
    pub seed: u64,
    /// Bus group of the topic names (`collect`).
    pub group: String,
    /// Simulator instance of the topic names (`sim0`).
    pub instance: String,
}

/// Errors of a collection run.
#[derive(Debug, thiserror::Error)]
pub enum CollectError {
    /// The env failed.
    #[error("env: {0}")]
    Env(#[from] dropj_env::EnvError),
    /// Writing failed.
    #[error("recording: {0}")]
    Dataset(#[from] dropj_dataset::DatasetError),
}

/// The topic base (with a leading `/`) of a simulator instance, by the recording convention of
/// `dropj_protocol::keys`.
pub fn base_topic(group: &str, instance: &str) -> String {
    dropj_protocol::keys::recording_base(group, "simulator", instance)
}

/// Plays the plan into `path`; calls `progress(episode, metrics)` after each episode.
pub fn collect(
    plan: &CollectPlan,
    path: &Path,
    mut progress: impl FnMut(u32, &EpisodeMetrics),
) -> Result<BagSummary, CollectError> {
    let kind: EnvKind = plan.sim.kind;
    let mut meta = BTreeMap::new();
    meta.insert("source".to_string(), "dropj-simulator collect".to_string());
    meta.insert("env_id".to_string(), kind.env_id().to_string());
    meta.insert("seed".to_string(), plan.seed.to_string());
    meta.insert("episodes".to_string(), plan.episodes.to_string());
    meta.insert(
        "sim_config".to_string(),
        toml::to_string(&plan.sim).unwrap_or_default(),
    );
    match plan.driver_kind {
        DriverKind::Scripted => {
            meta.insert(
                "driver_config".to_string(),
                toml::to_string(&plan.driver).unwrap_or_default(),
            );
        }
        DriverKind::Mix => {
            meta.insert("driver".to_string(), "mix".to_string());
            meta.insert(
                "mix_config".to_string(),
                toml::to_string(&plan.mix).unwrap_or_default(),
            );
        }
    }
    let mut bag = BagWriter::create(
        path,
        WriteOptions {
            metadata: meta,
            ..Default::default()
        },
    )?;
    let base = base_topic(&plan.group, &plan.instance);
    let (t_obs, t_tel, t_ep) = (
        format!("{base}/obs"),
        format!("{base}/telemetry"),
        format!("{base}/episode"),
    );
    let mut env = CarEnv::new(plan.sim.clone());
    let mut driver = match plan.driver_kind {
        DriverKind::Scripted => Driver::Scripted(Box::new(ScriptedDriver::new(
            plan.driver.clone(),
            plan.seed ^ 0xD21E,
        ))),
        DriverKind::Mix => Driver::Mix(Box::new(MixDriver::new(plan.mix.clone(), plan.seed))),
    };
    let mut clock = SimClock::new(plan.sim.dt_secs);
    for k in 0..plan.episodes {
        let seed = plan.seed + k as u64;
        let (obs, info) = env.reset(Some(seed))?;
        driver.reset(seed);
        let t = clock.tick();
        bag.write(&t_ep, t, &record::episode_start(kind, seed, t, 0))?;
        bag.write(&t_obs, t, &record::image(&obs, t, 0))?;
        bag.write(
            &t_tel,
            t,
            &record::telemetry(&info, 0.0, CarAction::default(), t, 0),
        )?;
        let end = loop {
            let action = driver.act(&env);
            let step = env.step(&action)?;
            let t = clock.tick();
            bag.write(&t_obs, t, &record::image(&step.obs, t, 0))?;
            bag.write(
                &t_tel,
                t,
                &record::telemetry(&step.info, step.reward, action, t, 0),
            )?;
            if step.done() {
                break step.end;
            }
        };
        let m = env.metrics();
        bag.write(
            &t_ep,
            clock.now_ns(),
            &record::episode_end(kind, seed, &m, end, clock.now_ns(), 0),
        )?;
        progress(k, &m);
    }
    Ok(bag.finish()?)
}

/// The driver of a collection run.
enum Driver {
    Scripted(Box<ScriptedDriver>),
    Mix(Box<MixDriver>),
}

impl Driver {
    fn reset(&mut self, episode_seed: u64) {
        match self {
            Driver::Scripted(d) => d.reset(),
            Driver::Mix(d) => d.reset(episode_seed),
        }
    }

    fn act(&mut self, env: &CarEnv) -> CarAction {
        match self {
            Driver::Scripted(d) => d.act(env),
            Driver::Mix(d) => d.act(env),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn collect_writes_episodes_the_dataset_reader_understands() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("cr.mcap");
        let plan = CollectPlan {
            sim: SimConfig {
                max_episode_steps: 40,
                ..SimConfig::for_kind(EnvKind::Cr)
            },
            driver_kind: DriverKind::Scripted,
            driver: DriverConfig::default(),
            mix: MixConfig::default(),
            episodes: 2,
            seed: 3,
            group: "collect".into(),
            instance: "sim0".into(),
        };
        let mut seen = 0;
        let summary = collect(&plan, &path, |_, m| {
            seen += 1;
            assert_eq!(m.steps, 40);
        })
        .expect("collect");
        assert_eq!(seen, 2);
        assert_eq!(
            summary
                .topic_counts
                .get("/dropj/collect/simulator/sim0/obs"),
            Some(&82)
        );
        assert_eq!(
            summary
                .topic_counts
                .get("/dropj/collect/simulator/sim0/episode"),
            Some(&4)
        );
        let ds = dropj_dataset::Dataset::open(std::slice::from_ref(&path)).expect("open");
        assert!(
            ds.skipped().is_empty(),
            "{:?}",
            ds.skipped().iter().map(|s| &s.reason).collect::<Vec<_>>()
        );
        assert_eq!(ds.episodes().len(), 2);
        assert_eq!(ds.episodes()[0].n_steps, 40);
        assert_eq!(ds.episodes()[1].seed, 4);
        let ep = ds.load(&ds.episodes()[0]).expect("load");
        assert_eq!(ep.actions.len(), 40);
    }

    fn plan(kind: DriverKind, seed: u64, episodes: u32, steps: u32) -> CollectPlan {
        CollectPlan {
            sim: SimConfig {
                max_episode_steps: steps,
                ..SimConfig::for_kind(EnvKind::Cr)
            },
            driver_kind: kind,
            driver: DriverConfig::default(),
            mix: MixConfig::default(),
            episodes,
            seed,
            group: "collect".into(),
            instance: "sim0".into(),
        }
    }

    /// FNV-1a over the bits of every recorded action of every episode.
    fn action_digest(path: &Path) -> (u64, Vec<CarAction>) {
        let ds = dropj_dataset::Dataset::open(&[path.to_path_buf()]).expect("open");
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut all = Vec::new();
        for ep in ds.episodes() {
            let e = ds.load(ep).expect("load");
            for a in &e.actions {
                for v in [a.steer, a.gas, a.brake] {
                    for b in v.to_bits().to_le_bytes() {
                        h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
                    }
                }
            }
            all.extend(e.actions);
        }
        (h, all)
    }

    #[test]
    fn the_scripted_path_records_the_same_actions_as_before_the_mix() {
        // Measured with the scripted driver before the driver mix existed (seed 7, two
        // episodes of 300 steps): the default path must stay the same trace.
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("s.mcap");
        collect(&plan(DriverKind::Scripted, 7, 2, 300), &path, |_, _| {}).expect("collect");
        let (digest, actions) = action_digest(&path);
        assert_eq!(actions.len(), 600);
        assert_eq!(digest, SCRIPTED_DIGEST, "{digest:#x}");
    }

    const SCRIPTED_DIGEST: u64 = 0x2c4f_b0d8_b467_4a25;

    #[test]
    fn the_mix_is_deterministic_and_covers_grass_hard_steer_and_braking() {
        let dir = tempfile::tempdir().expect("temp dir");
        let (a, b) = (dir.path().join("a.mcap"), dir.path().join("b.mcap"));
        collect(&plan(DriverKind::Mix, 11, 2, 500), &a, |_, _| {}).expect("collect a");
        collect(&plan(DriverKind::Mix, 11, 2, 500), &b, |_, _| {}).expect("collect b");
        let (da, acts) = action_digest(&a);
        assert_eq!(da, action_digest(&b).0, "same seed, same actions");
        assert_ne!(da, SCRIPTED_DIGEST);
        assert!(!acts.is_empty());
        let r = crate::coverage::coverage_of(&[a], 15, 0.2).expect("coverage");
        assert_eq!(r.episodes, 2);
        assert!(r.off_road_share() > 0.05, "{r}");
        assert!(r.hard_runs_at_least(10) >= 3, "{r}");
        assert!(r.brake_steps > 0, "{r}");
        let seen = r.patterns.iter().filter(|p| p.windows > 0).count();
        assert!(seen >= 10, "{seen} of 15 candidate patterns seen: {r}");
        let hard_on_grass: u64 = r.patterns[1..3].iter().map(|p| p.windows_off_road).sum();
        assert!(hard_on_grass > 0, "hard steer held into the grass: {r}");
    }
}
