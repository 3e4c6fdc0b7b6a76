//! `dropj-world-model` (launched as `dropj wm …`): train, evaluate and draw sheets of the
//! world model from the command line, and `serve` it on the bus. Argument parsing, printing
//! and the thin bus wiring of `serve` only (`serve.rs`); the work is done by the library.

#[cfg(feature = "service")]
mod serve;

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::{Args, Parser, Subcommand};
use dropj_model_wm::checkpoint;
use dropj_model_wm::config::TrainConfig;
use dropj_world_model::arch_file::load_arch;
use dropj_world_model::data::{HeldOut, PreparedEpisode, split_episodes};
use dropj_world_model::engine::Engine;
use dropj_world_model::eval::evaluate;
use dropj_world_model::source::DataArgs;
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
    let episodes = a.data.open(arch.vae.input_size_px)?;
    let frames: usize = (0..episodes.len()).map(|i| episodes.frame_count(i)).sum();
    println!(
        "data: {} episodes, {frames} frames, indexed in {:.1}s",
        episodes.len(),
        t0.elapsed().as_secs_f64()
    );
    let device = dropj_model_wm::device(a.gpu);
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
    print!("{}", out.summary(&a.out));
    Ok(())
}

fn run_eval(a: EvalArgs, sheets: bool) -> anyhow::Result<()> {
    let device = dropj_model_wm::device(a.gpu);
    let (model, manifest) = checkpoint::load(&a.checkpoint, None, &device)?;
    let size = manifest.arch.vae.input_size_px;
    let source = a.data.open(size)?;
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
    print!("{}", r.summary(eps.len()));
    Ok(())
}
