//! Shared by the dream-play tests: a tiny world model trained on a small "road world" (a grey
//! road between green grass, seen from a car that sits where Car Racing's car sits; steering
//! shifts the road sideways, as turning does in Car Racing's car-fixed view), trained once per
//! machine and kept in the temp directory, and "real" recordings of that world in the
//! simulator's topic layout, for the start states.

#![allow(dead_code)]

use std::path::{Path, PathBuf};

use burn::prelude::Device;
use dropj_dataset::{BagWriter, WriteOptions};
use dropj_model_wm::config::{ArchConfig, TrainConfig};
use dropj_protocol::msg::{CarAction, CarTelemetry, EpisodeEvent, Header, Image, Time};
use dropj_world_model::data::EpisodeData;
use dropj_world_model::engine::Engine;
use dropj_world_model::train::{TrainOptions, train};

/// Bump when the recipe below changes, so a stale cached model is not reused.
const RECIPE: &str = "road-v3";

/// Frame side of the road world (the quick preset's input).
pub const SIZE: usize = 84;

/// One frame of the road world: the road's centre `offset` pixels right of the car's column.
pub fn road_frame(offset: f32) -> Vec<u8> {
    let mut f = vec![0u8; SIZE * SIZE * 3];
    let centre = SIZE as f32 / 2.0 + offset;
    for y in 0..SIZE {
        for x in 0..SIZE {
            let on_road = (x as f32 + 0.5 - centre).abs() < 14.0;
            let p = if on_road {
                [105, 105, 105]
            } else if (y / 6) % 2 == 0 {
                [102, 204, 102]
            } else {
                [102, 230, 102]
            };
            f[(y * SIZE + x) * 3..][..3].copy_from_slice(&p);
        }
    }
    f
}

/// Episodes of the road world: steer held in random runs, the road moving 3 px per step
/// against the steer, within ±36 px.
pub fn road_episodes(n: usize, steps: usize, seed: u64) -> Vec<EpisodeData> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|e| {
            let mut offset: f32 = rng.random_range(-20.0..20.0);
            let mut frames = vec![road_frame(offset)];
            let mut actions = Vec::with_capacity(steps);
            let mut a = [0.0f32, 1.0, 0.0];
            for _ in 0..steps {
                if rng.random::<f32>() < 0.2 {
                    a = [
                        [-1.0f32, 0.0, 1.0][rng.random_range(0..3)],
                        if rng.random::<f32>() < 0.7 { 1.0 } else { 0.0 },
                        0.0,
                    ];
                }
                offset = (offset - 3.0 * a[0]).clamp(-36.0, 36.0);
                actions.push(a);
                frames.push(road_frame(offset));
            }
            EpisodeData {
                name: format!("road-{e}"),
                width: SIZE,
                height: SIZE,
                frames,
                actions,
            }
        })
        .collect()
}

/// The run metadata of a test run on `model`: `steps` per episode, the given start sources.
pub fn run_meta(
    model: &dropj_dream_play::model::DreamModel,
    steps: u32,
    sources: Vec<String>,
) -> dropj_dream_play::record::RunMeta {
    dropj_dream_play::record::RunMeta {
        group: "test".into(),
        instance: "dream0".into(),
        model_hash: model.hash().into(),
        checkpoint: model.dir().display().to_string(),
        env: dropj_dream_play::start::EnvKind::Cr,
        player: "synthetic".into(),
        player_config: "{}".into(),
        rate_hz: 33.0,
        temperature: 1.0,
        steps_per_episode: steps,
        seed: 5,
        start_sources: sources,
        frames: true,
        flush_every: std::time::Duration::from_millis(500),
    }
}

/// A fresh temp directory for one test (removed when it drops).
pub fn tmp(name: &str) -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix(&format!("dropj-dream-{name}-"))
        .tempdir()
        .expect("temp dir")
}

/// The trained tiny checkpoint (trained on first use, then reused).
pub fn checkpoint() -> PathBuf {
    // Tests of one binary run in parallel: one of them trains, the others wait.
    static TRAINING: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _one = TRAINING.lock().unwrap_or_else(|e| e.into_inner());
    // Cargo's scratch folder for integration tests: kept between runs and test binaries.
    let scratch = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    let dir = scratch.join(format!("dropj-dream-play-model-{RECIPE}"));
    if dir.join("world-model.json").exists()
        && dropj_model_wm::checkpoint::read_manifest(&dir).is_ok()
    {
        return dir;
    }
    let work = scratch.join(format!(
        "dropj-dream-play-model-{RECIPE}.tmp{}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&work);
    let arch = ArchConfig::quick();
    let episodes = road_episodes(16, 150, 7);
    let steps = 600;
    let opts = TrainOptions {
        arch,
        train: TrainConfig {
            vae_batch: 16,
            vae_max_steps: steps,
            vae_eval_every: steps,
            vae_max_secs: 60.0,
            mdn_batch: 8,
            mdn_seq_len: 32,
            mdn_max_steps: 14 * steps,
            mdn_eval_every: 14 * steps,
            mdn_max_secs: 60.0,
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
    let eps = road_episodes(n, steps, seed);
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
