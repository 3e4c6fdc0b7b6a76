//! `train` end to end on synthetic episodes, with both gradient engines: the validation curves
//! fall, the checkpoint loads, and the optimiser state for `--resume` is written.

use std::path::PathBuf;

use burn::prelude::*;
use dropj_model_wm::checkpoint::{self, StageStop};
use dropj_model_wm::config::{ArchConfig, TrainConfig};
use dropj_world_model::data::synthetic_episodes;
use dropj_world_model::engine::Engine;
use dropj_world_model::train::{TrainOptions, train};

fn tmp(name: &str) -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix(&format!("dropj-train-{name}-"))
        .tempdir()
        .expect("temp dir")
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

/// Trains into a fresh temporary directory, returned with the manifest (the directory is
/// removed when the returned `TempDir` drops).
fn run(engine: Engine, steps: usize) -> (tempfile::TempDir, PathBuf, checkpoint::Manifest) {
    run_schedule(engine, small_schedule(steps))
}

fn run_schedule(
    engine: Engine,
    schedule: TrainConfig,
) -> (tempfile::TempDir, PathBuf, checkpoint::Manifest) {
    let arch = ArchConfig::quick();
    let episodes = synthetic_episodes(4, 80, arch.vae.input_size_px, 3);
    let tmp_dir = tmp(&format!("{engine:?}"));
    let dir = tmp_dir.path().to_path_buf();
    let opts = TrainOptions {
        arch,
        train: schedule,
        out_dir: dir.clone(),
        resume: false,
        progress: false,
        engine,
    };
    let out = train(&episodes, &opts, &Device::flex()).expect("training runs");
    (tmp_dir, dir, out.manifest)
}

#[test]
fn kernels_training_lowers_both_validation_errors_and_writes_a_resumable_checkpoint() {
    let (_tmp, dir, m) = run(Engine::Kernels, 90);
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
    assert_eq!(m.progress.vae_stop, Some(StageStop::Steps));
    assert_eq!(m.progress.mdn_stop, Some(StageStop::Steps));
    let (_, loaded) =
        checkpoint::load(&dir, Some(&ArchConfig::quick()), &Device::flex()).expect("loads");
    assert_eq!(loaded.content_hash, m.content_hash);
    for f in [checkpoint::VAE_ADAM_FILE, checkpoint::MDN_ADAM_FILE] {
        let len = std::fs::metadata(dir.join(f)).map(|m| m.len()).unwrap_or(0);
        assert!(len > 1000, "{f}: {len} bytes");
    }
}

/// What makes `make demo`'s world model the same on a busy machine: its step budgets decide,
/// and a run of the same data, schedule and seed gives the same weights, bit for bit.
#[test]
fn two_runs_of_one_step_budget_train_the_same_weights() {
    let (_a, _, first) = run(Engine::Kernels, 24);
    let (_b, _, second) = run(Engine::Kernels, 24);
    assert_eq!(first.content_hash, second.content_hash);
    assert_eq!(first.progress.mdn_val_curve, second.progress.mdn_val_curve);
    let (_c, _, longer) = run(Engine::Kernels, 27);
    assert_ne!(
        first.content_hash, longer.content_hash,
        "3 more steps change the weights"
    );
}

/// A time budget that runs out first is recorded as such: the stage that it stopped trained
/// fewer steps than its step budget.
#[test]
fn a_stage_its_time_budget_stopped_says_so_in_the_manifest() {
    let schedule = TrainConfig {
        vae_max_secs: 0.0,
        ..small_schedule(12)
    };
    let (_tmp, dir, m) = run_schedule(Engine::Kernels, schedule);
    assert_eq!(m.progress.vae_stop, Some(StageStop::Time));
    assert_eq!(m.progress.vae_steps, 0);
    assert_eq!(m.progress.mdn_stop, Some(StageStop::Steps));
    assert_eq!(m.progress.mdn_steps, 12);
    let read = checkpoint::read_manifest(&dir).expect("manifest");
    assert_eq!(read.progress.vae_stop, Some(StageStop::Time));
    // a manifest written before the field existed still reads, with no stop recorded
    let mut json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join(checkpoint::MANIFEST_FILE)).expect("read"),
    )
    .expect("json");
    let p = json["progress"].as_object_mut().expect("progress");
    p.remove("vae_stop");
    p.remove("mdn_stop");
    let old: checkpoint::Manifest = serde_json::from_value(json).expect("old manifest");
    assert_eq!(old.progress.vae_stop, None);
}

#[test]
fn burn_engine_still_trains() {
    let (_tmp, dir, m) = run(Engine::Burn, 9);
    assert_eq!(m.progress.vae_steps, 9);
    assert!(m.progress.vae_val_curve.iter().all(|p| p.1.is_finite()));
    assert!(dir.join(checkpoint::VAE_OPTIM_FILE).exists());
}

/// The Adam step count recorded in a kernels Adam state file.
fn adam_steps(path: &std::path::Path) -> u64 {
    let bytes = std::fs::read(path).expect("adam state");
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).expect("safetensors");
    meta.metadata()
        .as_ref()
        .and_then(|m| m.get("t"))
        .and_then(|t| t.parse().ok())
        .expect("t")
}

#[test]
fn a_training_process_killed_mid_run_resumes_from_its_last_checkpoint() {
    let tmp_dir = tmp("killed");
    let dir = tmp_dir.path().to_path_buf();
    std::fs::create_dir_all(&dir).expect("dir");
    let exe = env!("CARGO_BIN_EXE_dropj-world-model");
    let schedule = |vae_max_steps: usize| {
        format!(
            "vae_batch = 8\nvae_eval_every = 5\nvae_max_steps = {vae_max_steps}\nvae_max_secs = 600.0\n\
             vae_val_frames = 16\nmdn_batch = 4\nmdn_seq_len = 8\nmdn_eval_every = 10\n\
             mdn_max_steps = 20\nval_fraction = 0.25\n"
        )
    };
    let long = dir.join("long.toml");
    std::fs::write(&long, schedule(1_000_000)).expect("toml");
    let args = |cfg: &std::path::Path| {
        let mut c = std::process::Command::new(exe);
        c.args([
            "train",
            "--synthetic",
            "4",
            "--synthetic-steps",
            "60",
            "--quiet",
        ])
        .arg("--out")
        .arg(dir.join("run"))
        .arg("--train-config")
        .arg(cfg);
        c
    };
    let mut child = dropj_tests::Kill(args(&long).spawn().expect("spawn train"));
    let manifest = dir.join("run").join(checkpoint::MANIFEST_FILE);
    let t0 = std::time::Instant::now();
    let steps_at_kill = loop {
        if let Ok(m) = checkpoint::read_manifest(&dir.join("run"))
            && m.progress.vae_steps >= 15
        {
            break m.progress.vae_steps;
        }
        assert!(
            t0.elapsed().as_secs() < 120,
            "no checkpoint with 15 VAE steps after 120 s ({})",
            manifest.display()
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    child.0.kill().expect("SIGKILL");
    let _ = child.0.wait();
    // whatever the kill interrupted, the checkpoint on disk loads and knows its steps
    let m = checkpoint::read_manifest(&dir.join("run")).expect("manifest after kill");
    assert!(m.progress.vae_steps >= steps_at_kill && !m.progress.vae_done);
    let before = m.progress.vae_steps;
    let adam_before = adam_steps(&dir.join("run").join(checkpoint::VAE_ADAM_FILE));
    assert!(adam_before >= 5, "Adam state saved with the checkpoints");

    let short = dir.join("short.toml");
    std::fs::write(&short, schedule(before + 10)).expect("toml");
    let out = args(&short).arg("--resume").output().expect("resume");
    assert!(
        out.status.success(),
        "resume failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let m = checkpoint::read_manifest(&dir.join("run")).expect("manifest");
    assert_eq!(
        m.progress.vae_steps,
        before + 10,
        "continued, not restarted"
    );
    assert!(m.progress.vae_done && m.progress.mdn_done);
    assert_eq!(m.progress.mdn_steps, 20);
    assert!(
        m.progress.vae_val_curve.iter().any(|p| p.0 <= before),
        "the killed run's validations are kept"
    );
    // The moments continue when they were saved with the checkpoint the run resumed (the
    // usual case); a kill between the two files leaves older moments, which are not used.
    let adam_after = adam_steps(&dir.join("run").join(checkpoint::VAE_ADAM_FILE));
    if adam_before == before as u64 {
        assert_eq!(adam_after, adam_before + 10, "Adam moments continued");
    } else {
        assert_eq!(adam_after, 10, "stale moments replaced by fresh ones");
    }
}
