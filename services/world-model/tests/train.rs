//! `train` end to end on synthetic episodes, with both gradient engines: the validation curves
//! fall, the checkpoint loads, and the optimiser state for `--resume` is written.

use std::path::PathBuf;

use burn::prelude::*;
use dropj_world_model::checkpoint;
use dropj_world_model::config::{ArchConfig, TrainConfig};
use dropj_world_model::data::synthetic_episodes;
use dropj_world_model::fast::Engine;
use dropj_world_model::train::{TrainOptions, train};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dropj-train-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn small_schedule(steps: usize) -> TrainConfig {
    TrainConfig {
        vae_batch: 16,
        vae_max_steps: steps,
        vae_eval_every: steps / 3,
        mdn_batch: 8,
        mdn_seq_len: 16,
        mdn_max_steps: steps,
        mdn_eval_every: steps / 3,
        val_fraction: 0.25,
        vae_val_frames: 64,
        ..TrainConfig::default()
    }
}

fn run(engine: Engine, steps: usize) -> (PathBuf, checkpoint::Manifest) {
    let arch = ArchConfig::quick();
    let episodes = synthetic_episodes(4, 80, arch.vae.input_size_px, 3);
    let dir = tmp(&format!("{engine:?}"));
    let opts = TrainOptions {
        arch,
        train: small_schedule(steps),
        out_dir: dir.clone(),
        resume: false,
        progress: false,
        engine,
    };
    let out = train(&episodes, &opts, &Device::flex()).expect("training runs");
    (dir, out.manifest)
}

#[test]
fn kernels_training_lowers_both_validation_errors_and_writes_a_resumable_checkpoint() {
    let (dir, m) = run(Engine::Kernels, 90);
    let vae = &m.progress.vae_val_curve;
    assert!(vae.len() >= 3, "{vae:?}");
    assert!(
        vae[vae.len() - 1].1 < 0.7 * vae[0].1,
        "VAE validation MSE should fall: {vae:?}"
    );
    let mdn = &m.progress.mdn_val_curve;
    assert!(
        mdn.iter().all(|p| p.1.is_finite()) && mdn[mdn.len() - 1].1 <= mdn[0].1,
        "MDN-RNN next-latent MSE should not rise: {mdn:?}"
    );
    assert_eq!(m.progress.vae_steps, 90);
    assert_eq!(m.progress.mdn_steps, 90);
    let (_, loaded) =
        checkpoint::load(&dir, Some(&ArchConfig::quick()), &Device::flex()).expect("loads");
    assert_eq!(loaded.content_hash, m.content_hash);
    for f in [checkpoint::VAE_ADAM_FILE, checkpoint::MDN_ADAM_FILE] {
        let len = std::fs::metadata(dir.join(f)).map(|m| m.len()).unwrap_or(0);
        assert!(len > 1000, "{f}: {len} bytes");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn burn_engine_still_trains() {
    let (dir, m) = run(Engine::Burn, 9);
    assert_eq!(m.progress.vae_steps, 9);
    assert!(m.progress.vae_val_curve.iter().all(|p| p.1.is_finite()));
    assert!(dir.join(checkpoint::VAE_OPTIM_FILE).exists());
    std::fs::remove_dir_all(&dir).ok();
}
