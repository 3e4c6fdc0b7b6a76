//! `dropj-world-model` (launched as `dropj wm …`): train, evaluate and draw sheets of the
//! world model from the command line, and `serve` it on the bus. Argument parsing, printing
//! and the thin bus wiring of `serve` only (`serve.rs`); the work is done by the library.

#[cfg(feature = "service")]
mod serve;

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::{Args, Parser, Subcommand};
use dropj_world_model::checkpoint;
use dropj_world_model::config::{ArchConfig, TrainConfig};
use dropj_world_model::data::{
    EpisodeSource, HeldOut, PreparedEpisode, split_episodes, synthetic_episodes,
};
use dropj_world_model::engine::Engine;
use dropj_world_model::eval::evaluate;
use dropj_world_model::train::{TrainOptions, train};

/// The dropj world model (VAE + MDN-RNN): train, evaluate, draw sheets.
#[derive(Parser, Debug)]
#[command(name = "dropj-world-model", version)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Train a world model from recordings (or synthetic data) into a checkpoint directory.
    Train(TrainArgs),
    /// Print the held-out figures: next-latent error vs copy-last, open-loop dream frames vs
    /// holding the first frame (15 steps by default) and how far the dreams get.
    Eval(EvalArgs),
    /// Write the reconstruction and dream sheets of a checkpoint on held-out episodes.
    Sheets(EvalArgs),
    /// Serve a checkpoint on the bus: encode, decode, dream-reset and dream-step queryables
    /// and the model-version topic.
    #[cfg(feature = "service")]
    Serve(serve::ServeArgs),
    /// Print a checkpoint's manifest (architecture, hash, metrics).
    Info {
        /// Checkpoint directory.
        checkpoint: PathBuf,
    },
}

#[derive(Args, Debug, Clone)]
struct DataArgs {
    /// MCAP recordings: files or directories of *.mcap (needs the dataset crate; see README).
    #[arg(long = "data", num_args = 1..)]
    data: Vec<PathBuf>,
    /// Instead of recordings, generate this many synthetic action-driven episodes.
    #[arg(long)]
    synthetic: Option<usize>,
    /// Steps per synthetic episode.
    #[arg(long, default_value_t = 300)]
    synthetic_steps: usize,
    /// Seed of the synthetic data.
    #[arg(long, default_value_t = 0)]
    synthetic_seed: u64,
}

#[derive(Args, Debug)]
struct TrainArgs {
    #[command(flatten)]
    data: DataArgs,
    /// Architecture: a preset (quick = CPU default, sharp = frames a labeller reads (2× the VAE cost), cr = paper CR, ocr = paper OCR, vae64), or
    /// a file: TOML or JSON with the fields of a manifest's `arch`, or a checkpoint's
    /// world-model.json itself (its architecture is taken).
    #[arg(long, default_value = "quick")]
    config: String,
    /// TOML file overriding training hyper-parameters (keys of TrainConfig).
    #[arg(long)]
    train_config: Option<PathBuf>,
    /// Checkpoint directory (weights, manifest, curves, sheets).
    #[arg(long, default_value = "runs/wm-quick")]
    out: PathBuf,
    /// Continue from the checkpoint in --out (refused if its architecture differs).
    #[arg(long)]
    resume: bool,
    /// A wall-clock cap in minutes, split 70/30 between the VAE and the MDN-RNN. Without it
    /// the step budgets decide, so that a busy machine trains the same model, only later (the
    /// default guards, 15 + 10 minutes, stop only a machine far slower than a 2-core VM). With
    /// it, a slower machine trains fewer steps: the summary says which stage the time stopped.
    #[arg(long)]
    minutes: Option<f64>,
    /// Hide progress bars.
    #[arg(long)]
    quiet: bool,
    /// Use the wgpu GPU backend (build with --features wgpu).
    #[arg(long)]
    gpu: bool,
    /// Who computes the training gradients: kernels = dropj-kernels' hand-derived CPU passes
    /// (the same loss and gradients, faster than burn on the CPU: see BENCHMARKS.md); burn =
    /// burn's autodiff on the chosen device; auto = burn with --gpu, kernels otherwise.
    #[arg(long, value_enum, default_value_t = Engine::Auto)]
    engine: Engine,
}

#[derive(Args, Debug)]
struct EvalArgs {
    /// Checkpoint directory.
    #[arg(long)]
    checkpoint: PathBuf,
    #[command(flatten)]
    data: DataArgs,
    /// Use only the held-out split of the data (same fraction and seed as training).
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    held_out: bool,
    /// Where sheets go (default: the checkpoint directory).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Use the wgpu GPU backend (build with --features wgpu).
    #[arg(long)]
    gpu: bool,
    /// `eval`: steps of each open-loop dream rollout (the planner's H is 15 or 25).
    #[arg(long, default_value_t = 15, value_parser = clap::value_parser!(u64).range(1..=200))]
    horizon: u64,
    /// `eval`: teacher-forced steps after an LSTM reset before each rollout starts (0: the
    /// dream starts from a reset (c, h), as the planner's does at every 50th step).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(0..=49))]
    warmup: u64,
}

/// The episodes to work on: synthetic ones in memory, or recordings indexed and read one
/// episode at a time.
fn open_data(args: &DataArgs, size: usize) -> anyhow::Result<Box<dyn EpisodeSource>> {
    if let Some(n) = args.synthetic {
        return Ok(Box::new(synthetic_episodes(
            n,
            args.synthetic_steps,
            size,
            args.synthetic_seed,
        )));
    }
    if args.data.is_empty() {
        bail!("give --data <recordings…> or --synthetic <episodes>");
    }
    open_recordings(&args.data)
}

#[cfg(feature = "recordings")]
fn open_recordings(paths: &[PathBuf]) -> anyhow::Result<Box<dyn EpisodeSource>> {
    Ok(Box::new(dropj_world_model::dataset_io::Recordings::open(
        paths,
    )?))
}

#[cfg(not(feature = "recordings"))]
fn open_recordings(paths: &[PathBuf]) -> anyhow::Result<Box<dyn EpisodeSource>> {
    bail!(
        "this build cannot read recordings ({} paths given): rebuild with \
         `--features recordings`, or use --synthetic N",
        paths.len()
    )
}

const NAME: &str = "dropj-world-model";

fn main() -> std::process::ExitCode {
    let (args, check) = dropj_app::check_args_mode();
    let cli = Cli::parse_from(args);
    if check {
        return dropj_app::check_report(NAME, &cli.problems());
    }
    dropj_app::main_sync(NAME, || run(cli))
}

/// `path` must be a checkpoint directory with a readable manifest.
fn checkpoint_problem(flag: &str, path: &std::path::Path) -> Option<String> {
    checkpoint::read_manifest(path).err().map(|e| {
        format!(
            "{flag} {}: not a readable checkpoint: {e:#}",
            path.display()
        )
    })
}

impl DataArgs {
    fn problems(&self) -> Vec<String> {
        if self.synthetic.is_some() {
            return Vec::new();
        }
        if self.data.is_empty() {
            return vec!["give --data <recordings…> or --synthetic <episodes>".into()];
        }
        self.data
            .iter()
            .filter(|p| !p.exists())
            .map(|p| format!("--data {}: no such file or directory", p.display()))
            .collect()
    }
}

impl Cli {
    /// What `--check-args` (`dropj validate`) reports: paths that must exist, values that
    /// parsing alone cannot refuse.
    fn problems(&self) -> Vec<String> {
        let mut p = Vec::new();
        match &self.cmd {
            Cmd::Train(a) => {
                p.extend(a.data.problems());
                if let Err(e) = load_arch(&a.config) {
                    p.push(format!("{e:#}"));
                }
                if let Some(t) = a.train_config.as_ref().filter(|t| !t.is_file()) {
                    p.push(format!("--train-config {}: no such file", t.display()));
                }
                if let Some(m) = a.minutes.filter(|m| !(*m > 0.0 && m.is_finite())) {
                    p.push(format!("--minutes {m}: must be a positive number"));
                }
            }
            Cmd::Eval(a) | Cmd::Sheets(a) => {
                p.extend(a.data.problems());
                p.extend(checkpoint_problem("--checkpoint", &a.checkpoint));
            }
            #[cfg(feature = "service")]
            Cmd::Serve(a) => p.extend(a.problems()),
            Cmd::Info { checkpoint } => p.extend(checkpoint_problem("checkpoint", checkpoint)),
        }
        p
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.cmd {
        Cmd::Train(a) => run_train(a),
        Cmd::Eval(a) => run_eval(a, false),
        Cmd::Sheets(a) => run_eval(a, true),
        #[cfg(feature = "service")]
        Cmd::Serve(a) => serve::run(a),
        Cmd::Info { checkpoint } => {
            let m = checkpoint::read_manifest(&checkpoint)?;
            println!("{}", serde_json::to_string_pretty(&m)?);
            Ok(())
        }
    }
}

/// A preset by name, or an architecture file (TOML, or JSON such as the `arch` of a manifest).
fn load_arch(config: &str) -> anyhow::Result<ArchConfig> {
    if let Some(a) = ArchConfig::preset(config) {
        return Ok(a);
    }
    let path = std::path::Path::new(config);
    if !path.is_file() {
        anyhow::bail!(
            "--config {config:?} is neither a preset ({}) nor a file",
            ArchConfig::PRESETS.join(", ")
        );
    }
    let text = std::fs::read_to_string(path).with_context(|| config.to_string())?;
    let arch: ArchConfig = if config.ends_with(".json") {
        let v: serde_json::Value =
            serde_json::from_str(&text).with_context(|| config.to_string())?;
        // a checkpoint manifest (`world-model.json`): take its architecture
        let v = match v.get("format").and_then(|f| f.as_str()) {
            Some(checkpoint::FORMAT) => v.get("arch").cloned().unwrap_or(serde_json::Value::Null),
            _ => v,
        };
        serde_json::from_value(v).with_context(|| config.to_string())?
    } else {
        toml::from_str(&text).with_context(|| config.to_string())?
    };
    arch.validate()
        .map_err(|e| anyhow::anyhow!("{config}: invalid architecture: {e}"))?;
    Ok(arch)
}

fn run_train(a: TrainArgs) -> anyhow::Result<()> {
    let arch = load_arch(&a.config)?;
    let mut cfg = match &a.train_config {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| p.display().to_string())?;
            toml::from_str::<TrainConfig>(&text).with_context(|| p.display().to_string())?
        }
        None => TrainConfig::default(),
    };
    if let Some(m) = a.minutes {
        cfg.vae_max_secs = m * 60.0 * 0.7;
        cfg.mdn_max_secs = m * 60.0 * 0.3;
    }
    let t0 = std::time::Instant::now();
    let episodes = open_data(&a.data, arch.vae.input_size_px)?;
    let frames: usize = (0..episodes.len()).map(|i| episodes.frame_count(i)).sum();
    println!(
        "data: {} episodes, {frames} frames, indexed in {:.1}s",
        episodes.len(),
        t0.elapsed().as_secs_f64()
    );
    let device = dropj_world_model::device(a.gpu);
    let opts = TrainOptions {
        arch,
        train: cfg,
        out_dir: a.out.clone(),
        resume: a.resume,
        progress: !a.quiet,
        engine: a.engine.resolve(a.gpu),
    };
    if a.gpu && opts.engine == Engine::Kernels {
        tracing::warn!(
            "--engine kernels computes the gradients on the CPU; --gpu only runs validation and \
             sheets on the GPU (use --engine burn or auto to train there)"
        );
    }
    let out = train(episodes.as_ref(), &opts, &device)?;
    let m = &out.manifest;
    println!(
        "checkpoint: {} (sha256 {})",
        a.out.display(),
        m.content_hash
    );
    println!(
        "trained {} VAE steps and {} MDN-RNN steps in {:.1}s (this run; {:.1}s in all)",
        m.progress.vae_steps, m.progress.mdn_steps, out.secs, m.progress.train_secs
    );
    for (name, stop) in [
        ("VAE", m.progress.vae_stop),
        ("MDN-RNN", m.progress.mdn_stop),
    ] {
        if let Some(stop) = stop {
            println!("  {name} stopped at {}", stop.describe());
        }
    }
    for (k, v) in &m.metrics {
        println!("  {k}: {v:.6}");
    }
    println!("curves and sheets written next to the checkpoint");
    Ok(())
}

fn run_eval(a: EvalArgs, sheets: bool) -> anyhow::Result<()> {
    let device = dropj_world_model::device(a.gpu);
    let (model, manifest) = checkpoint::load(&a.checkpoint, None, &device)?;
    let size = manifest.arch.vae.input_size_px;
    let source = open_data(&a.data, size)?;
    if source.len() < 2 {
        bail!(
            "need at least 2 episodes (the split holds one out), got {}",
            source.len()
        );
    }
    // the training run's split; only the episodes used are read
    let (train_eps, val_eps) = split_episodes(
        source.len(),
        manifest.train.val_fraction,
        manifest.train.seed,
    );
    let picked: Vec<usize> = if a.held_out {
        val_eps
    } else {
        train_eps.into_iter().chain(val_eps).collect()
    };
    if sheets {
        let out = a.out.unwrap_or_else(|| a.checkpoint.clone());
        std::fs::create_dir_all(&out)?;
        let held = HeldOut::open(source.as_ref(), picked, size, 0)?;
        let lat = held.encode(&model, &device)?;
        dropj_world_model::sheets::write_sheets(&out, &model, &held, &lat, size, &device)
            .map_err(anyhow::Error::msg)?;
        println!(
            "wrote {} and {}",
            out.join("sheet-reconstruction.png").display(),
            out.join("sheet-dream.png").display()
        );
        return Ok(());
    }
    let eps: Vec<PreparedEpisode> = picked
        .iter()
        .map(|&i| source.load(i, size))
        .collect::<Result<_, _>>()
        .map_err(anyhow::Error::msg)?;
    let r = evaluate(
        &model,
        &eps,
        size,
        &device,
        a.horizon as usize,
        a.warmup as usize,
    )?;
    println!("held-out episodes: {}", eps.len());
    println!(
        "next-latent MSE: MDN-RNN {:.5} vs copy-last {:.5} ({:.1} % lower; target ≥ 30 %) over {} transitions",
        r.latent.model_mse,
        r.latent.copy_last_mse,
        r.latent.improvement_pct(),
        r.latent.transitions
    );
    println!(
        "{}-step open-loop frame MSE: dream {:.5} vs hold-first-frame {:.5} ({}) over {} rollouts",
        r.open_loop.horizon,
        r.open_loop.dream_mse,
        r.open_loop.hold_first_mse,
        if r.open_loop.dream_mse < r.open_loop.hold_first_mse {
            "dream closer"
        } else {
            "dream NOT closer"
        },
        r.open_loop.rollouts
    );
    println!(
        "  how far the {}-step dreams get: their last latent is nearest the real one {:.1} steps ahead (median; {} keeps pace with the real future)",
        r.open_loop.horizon, r.open_loop.matched_last_step, r.open_loop.horizon
    );
    println!(
        "  (latent variance per dimension {:.5}: copy-last error is {:.2} % of it)",
        r.latent.target_var,
        100.0 * r.latent.copy_last_mse / r.latent.target_var.max(1e-12)
    );
    if let Some(l) = r.long_dream {
        println!(
            "{}-step closed-loop dreams (tau 0.1 mean, from step 50): |z| beyond twice the real frames' {:.2} from step {} (median of {}), {:.1} % of steps{}",
            l.horizon,
            l.real_max_norm,
            l.median_drift_step,
            l.dreams,
            100.0 * l.drifted_share,
            if l.drifted_share > 0.0 {
                " (the dreams leave the VAE's manifold)"
            } else {
                ""
            }
        );
    }
    println!("VAE reconstruction MSE: {:.5}", r.vae_recon_mse);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_is_a_preset_or_an_architecture_file() {
        assert_eq!(load_arch("cr").expect("preset"), ArchConfig::cr());
        let tmp_dir = tempfile::tempdir().expect("temp dir");
        let dir = tmp_dir.path().to_path_buf();
        std::fs::create_dir_all(&dir).expect("dir");
        let mut a = ArchConfig::quick();
        a.name = "quick-direct".into();
        a.mdn.residual = false;
        let json = dir.join("a.json");
        std::fs::write(&json, serde_json::to_string(&a).expect("json")).expect("write");
        assert_eq!(
            load_arch(json.to_str().expect("utf-8")).expect("json file"),
            a
        );
        let toml_path = dir.join("a.toml");
        std::fs::write(&toml_path, toml::to_string(&a).expect("toml")).expect("write");
        assert_eq!(
            load_arch(toml_path.to_str().expect("utf-8")).expect("toml file"),
            a
        );
        let manifest = dir.join("world-model.json");
        let m = checkpoint::Manifest::new(a.clone(), TrainConfig::default());
        std::fs::write(&manifest, serde_json::to_string(&m).expect("json")).expect("write");
        assert_eq!(
            load_arch(manifest.to_str().expect("utf-8")).expect("manifest"),
            a
        );
        a.vae.decoder.pop();
        std::fs::write(&json, serde_json::to_string(&a).expect("json")).expect("write");
        let e = load_arch(json.to_str().expect("utf-8")).expect_err("broken decoder");
        assert!(e.to_string().contains("invalid architecture"), "{e}");
        let e = load_arch("no-such-preset").expect_err("neither");
        assert!(e.to_string().contains("neither a preset"), "{e}");
    }
}
