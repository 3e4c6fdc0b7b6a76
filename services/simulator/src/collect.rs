//! Headless data collection: the scripted driver plays N episodes and every frame, telemetry and
//! episode boundary is written to an MCAP recording through `dropj_dataset::BagWriter`, following
//! the recording conventions (base `dropj/<group>/simulator/<instance>`, topics with a leading
//! `/`, log time = simulated time). The CLI (progress bar, paths) is in `main.rs`.

use crate::config::{EnvKind, SimConfig};
use crate::driver::{DriverConfig, ScriptedDriver};
use crate::env::{CarEnv, EpisodeMetrics};
use crate::record::{self, SimClock};
use dropj_dataset::{BagSummary, BagWriter, WriteOptions};
use dropj_env::Env;
use dropj_protocol::msg::CarAction;
use std::collections::BTreeMap;
use std::path::Path;

/// What to collect.
#[derive(Debug, Clone)]
pub struct CollectPlan {
    /// Env configuration.
    pub sim: SimConfig,
    /// Driver configuration.
    pub driver: DriverConfig,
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
    meta.insert(
        "driver_config".to_string(),
        toml::to_string(&plan.driver).unwrap_or_default(),
    );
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
    let mut driver = ScriptedDriver::new(plan.driver.clone(), plan.seed ^ 0xD21E);
    let mut clock = SimClock::new(plan.sim.dt_secs);
    for k in 0..plan.episodes {
        let seed = plan.seed + k as u64;
        let (obs, info) = env.reset(Some(seed))?;
        driver.reset();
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
            driver: DriverConfig::default(),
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
}
