//! Shared by the dream-play tests: a tiny world model trained on the world model's synthetic
//! episodes (a red car on a grey road between green verges; steering moves the car sideways),
//! trained once per machine and kept in the temp directory, and "real" recordings of those
//! episodes in the simulator's topic layout, for the start states.

#![allow(dead_code)]

use std::path::{Path, PathBuf};

use burn::prelude::Device;
use dropj_dataset::{BagWriter, WriteOptions};
use dropj_protocol::msg::{CarAction, CarTelemetry, EpisodeEvent, Header, Image, Time};
use dropj_world_model::config::{ArchConfig, TrainConfig};
use dropj_world_model::data::synthetic_episodes;
use dropj_world_model::engine::Engine;
use dropj_world_model::train::{TrainOptions, train};

/// Bump when the recipe below changes, so a stale cached model is not reused.
const RECIPE: &str = "v1";

/// A fresh temp directory for one test.
pub fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dropj-dream-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

/// The trained tiny checkpoint (trained on first use, then reused).
pub fn checkpoint() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("dropj-dream-play-model-{RECIPE}"));
    if dir.join("world-model.json").exists()
        && dropj_world_model::checkpoint::read_manifest(&dir).is_ok()
    {
        return dir;
    }
    let work = std::env::temp_dir().join(format!(
        "dropj-dream-play-model-{RECIPE}.tmp{}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&work);
    let arch = ArchConfig::quick();
    let episodes = synthetic_episodes(6, 120, arch.vae.input_size_px, 7);
    let steps = 240;
    let opts = TrainOptions {
        arch,
        train: TrainConfig {
            vae_batch: 16,
            vae_max_steps: steps,
            vae_eval_every: steps,
            mdn_batch: 8,
            mdn_seq_len: 32,
            mdn_max_steps: steps,
            mdn_eval_every: steps,
            val_fraction: 0.2,
            vae_val_frames: 32,
            ..TrainConfig::default()
        },
        out_dir: work.clone(),
        resume: false,
        progress: false,
        engine: Engine::Kernels,
    };
    train(&episodes, &opts, &Device::flex()).expect("tiny world model trains");
    // Another test may have finished first: either copy is good.
    if std::fs::rename(&work, &dir).is_err() {
        let _ = std::fs::remove_dir_all(&work);
    }
    dir
}

/// Writes `n` synthetic episodes of `steps` steps as a simulator recording (`CarRacing`).
pub fn write_recording(path: &Path, n: usize, steps: usize, seed: u64) {
    let eps = synthetic_episodes(n, steps, 84, seed);
    let base = dropj_protocol::keys::recording_base("test", "simulator", "sim0");
    let mut w = BagWriter::create(path, WriteOptions::default()).expect("create recording");
    let mut t = 1u64;
    for (e, ep) in eps.iter().enumerate() {
        let stamp0 = (e as u64) * 1_000_000_000_000;
        let header = |k: usize| Header {
            stamp: Time::from_nanos(stamp0 + k as u64 * 20_000_000),
            frame_id: "env0".into(),
        };
        let mut tick = || {
            t += 1;
            t
        };
        let start = EpisodeEvent {
            header: header(0),
            kind: 0,
            env_id: "CarRacing-dropj-v1".into(),
            seed: e as u64,
            ..EpisodeEvent::default()
        };
        w.write(&format!("{base}/episode"), tick(), &start)
            .expect("write");
        for (k, f) in ep.frames.iter().enumerate() {
            let a = if k == 0 {
                CarAction::default()
            } else {
                let a = ep.actions[k - 1];
                CarAction {
                    steer: a[0],
                    gas: a[1],
                    brake: a[2],
                }
            };
            let img = Image {
                header: header(k),
                height: 84,
                width: 84,
                encoding: "rgb8".into(),
                is_bigendian: 0,
                step: 84 * 3,
                data: f.clone(),
            };
            w.write(&format!("{base}/obs"), tick(), &img)
                .expect("write");
            let tm = CarTelemetry {
                header: header(k),
                step: k as u32,
                action: a,
                ..CarTelemetry::default()
            };
            w.write(&format!("{base}/telemetry"), tick(), &tm)
                .expect("write");
        }
        let end = EpisodeEvent {
            header: header(steps),
            kind: 1,
            env_id: "CarRacing-dropj-v1".into(),
            seed: e as u64,
            steps: steps as u32,
            end_reason: "time_limit".into(),
            ..EpisodeEvent::default()
        };
        w.write(&format!("{base}/episode"), tick(), &end)
            .expect("write");
    }
    w.finish().expect("finish recording");
}
