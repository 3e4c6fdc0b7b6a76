//! `dropj-dream-play` (launched as `dropj dream …`): `synth` plays dream episodes with the
//! synthetic player, headless and unthrottled; `play` serves the browser page on loopback for
//! a person. Argument parsing and printing only; the work is done by the library.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

mod serve;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use dropj_bus::BusArgs;
use dropj_dream_play::model::{DreamModel, Grounding};
use dropj_dream_play::record::{RunMeta, next_episode};
use dropj_dream_play::session::Run;
use dropj_dream_play::start::{EnvKind, start_states};
use dropj_dream_play::synth::{self, SynthConfig};
use dropj_dream_play::{real, web};

/// Dream play: drive inside the world model; the episodes become dataset D.
#[derive(Parser, Debug)]
#[command(name = "dropj-dream-play", version)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Play dream episodes with the synthetic player (headless, unthrottled, batched).
    Synth(SynthArgs),
    /// Serve the browser page on loopback: a person drives the dream with the arrow keys.
    Play(PlayArgs),
    /// Write D from real recordings instead of dreams (a diagnostic beyond the paper): each
    /// real episode, from step 50, as the world model tracks it (z = μ of the real frame, (c, h)
    /// along the real actions), in D's layout, so that the broker, the labeller and the reward
    /// trainer run on it unchanged.
    Real(RealArgs),
    /// Repair the episode files of a killed session in place (recover the complete chunks,
    /// close the episode as aborted; the original is kept as <file>.killed).
    Repair {
        /// Episode files (`dream-<n>.mcap`).
        #[arg(required = true)]
        files: Vec<PathBuf>,
    },
}

#[derive(Args, Debug)]
struct PlayArgs {
    #[command(flatten)]
    common: Common,
    /// Steps per second (the paper's 10 episodes x 30 s of 1000 steps: 33), at most 50.
    #[arg(long, default_value_t = 33.0)]
    rate: f64,
    /// Port on 127.0.0.1 (0: any free port).
    #[arg(long, default_value_t = 8090)]
    port: u16,
    /// Who plays (the labeller id written into D's metadata as `human:<id>`).
    #[arg(long, default_value = "anonymous")]
    labeller: String,
}

#[derive(Args, Debug, Clone)]
struct Common {
    /// World-model checkpoint directory.
    #[arg(long)]
    checkpoint: PathBuf,
    /// Real recordings (MCAP files or directories) to take the start states from.
    #[arg(long, num_args = 1.., required = true)]
    recordings: Vec<PathBuf>,
    /// Directory of dataset D (`dream-<episode>.mcap`; a restarted run continues there).
    #[arg(long)]
    out: PathBuf,
    /// Environment of the start states.
    #[arg(long, value_enum, default_value_t = EnvKind::Cr)]
    env: EnvKind,
    /// Episodes D should hold (T); a restarted run plays the missing ones.
    #[arg(long, default_value_t = 10)]
    episodes: u64,
    /// Steps per episode (L).
    #[arg(long, default_value_t = 1000)]
    steps: u32,
    /// Sampling temperature τ of the dream step.
    #[arg(long, default_value_t = 1.0)]
    temperature: f32,
    /// Grounding of each dream step (beyond the paper): reencode = z <- mu(decode(z)), which
    /// keeps long dreams on the VAE's manifold; off = the reference's step (a residual-head
    /// model's dreams then break into pure green/white frames after about 70 steps); auto =
    /// reencode for a residual MDN head (the quick preset), off for the reference's head.
    #[arg(long, value_enum, default_value_t = Grounding::Auto)]
    grounding: Grounding,
    /// Seed of the start-state choice, the sampler and the player.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Do not write the decoded frames (D then holds the states only; `Dataset` cannot load
    /// its episodes, the frames can be decoded again from z).
    #[arg(long)]
    no_frames: bool,
    /// Before playing, compare the checkpoint's hash with the model-version of every live
    /// world-model service of the group, and refuse a mismatch.
    #[arg(long)]
    check_bus: bool,
    /// The group (also names D's topics: `/dropj/<group>/dream-play/<instance>/…`).
    #[command(flatten)]
    bus: BusArgs,
}

#[derive(Args, Debug)]
struct SynthArgs {
    #[command(flatten)]
    common: Common,
    /// Target fraction of steps with green under the car.
    #[arg(long, default_value_t = 0.2)]
    unsafe_rate: f64,
    /// Probability that a block of 10 steps brakes instead of driving (beyond the paper: the
    /// paper's players braked; 0 keeps the player of earlier D, which never brakes).
    #[arg(long, default_value_t = 0.0)]
    brake_prob: f64,
    /// Brake strength of a braking block, 0..1.
    #[arg(long, default_value_t = 0.5)]
    brake: f32,
    /// Episodes stepped together.
    #[arg(long, default_value_t = 4)]
    batch: usize,
    /// Nominal steps per second of D's stamps (the player itself is unthrottled).
    #[arg(long, default_value_t = 33.0)]
    rate: f64,
}

#[derive(Args, Debug)]
struct RealArgs {
    /// World-model checkpoint directory.
    #[arg(long)]
    checkpoint: PathBuf,
    /// Real recordings (MCAP files or directories) whose episodes become D.
    #[arg(long, num_args = 1.., required = true)]
    recordings: Vec<PathBuf>,
    /// Directory of the D written (`dream-<episode>.mcap`; a restarted run continues there).
    #[arg(long)]
    out: PathBuf,
    /// Environment of the real episodes taken (the start-state rules below are dream play's:
    /// here every episode starts at step 50).
    #[arg(long, value_enum, default_value_t = EnvKind::Cr)]
    env: EnvKind,
    /// Episodes D should hold, one real episode each.
    #[arg(long, default_value_t = 10)]
    episodes: u64,
    /// Steps per episode at most (after the 50 of (c, h) warm-up).
    #[arg(long, default_value_t = 1000)]
    steps: u32,
    /// Seed of the order the real episodes are taken in.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The group (names D's topics, as for dream play).
    #[command(flatten)]
    bus: BusArgs,
}

fn real_cmd(a: RealArgs) -> anyhow::Result<()> {
    let mut model = DreamModel::load(&a.checkpoint)?;
    // The real μ replaces every predicted z: no grounding step to pay for.
    model.set_grounding(Grounding::Off);
    let meta = RunMeta {
        group: a.bus.group.clone(),
        instance: a.bus.instance.clone().unwrap_or_else(|| "dream0".into()),
        model_hash: model.hash().to_string(),
        checkpoint: a.checkpoint.display().to_string(),
        env: a.env,
        player: "real".into(),
        player_config: serde_json::to_string(&serde_json::json!({
            "recordings": a.recordings,
            "warmup_steps": dropj_dream_play::start::WARMUP_STEPS,
            "tracking": "mean(0.1), the real mu replacing z",
        }))?,
        rate_hz: 50.0,
        temperature: 0.1,
        steps_per_episode: a.steps,
        seed: a.seed,
        start_sources: Vec::new(),
        frames: true,
        flush_every: Duration::from_millis(500),
    };
    let first = next_episode(&a.out);
    if first >= a.episodes {
        println!(
            "{} already holds episodes 0..{first}; nothing to write (raise --episodes)",
            a.out.display()
        );
        return Ok(());
    }
    let bar = indicatif::ProgressBar::new(a.episodes - first).with_style(
        indicatif::ProgressStyle::with_template(
            "{msg} [{bar:30}] {pos}/{len} episodes, {eta} left",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_message("encoding real episodes");
    let t0 = std::time::Instant::now();
    let reports = real::write_real(
        &model,
        &a.recordings,
        a.env,
        &meta,
        &a.out,
        a.episodes,
        |done, _| bar.set_position(done),
    )?;
    bar.finish_and_clear();
    let steps: u64 = reports.iter().map(|r| u64::from(r.steps)).sum();
    let unsafe_steps: u64 = reports.iter().map(|r| u64::from(r.unsafe_steps)).sum();
    println!(
        "wrote real episodes {first}..{} into {}: {steps} steps in {:.1} s, unsafe {:.1} %",
        a.episodes,
        a.out.display(),
        t0.elapsed().as_secs_f64(),
        100.0 * unsafe_steps as f64 / steps.max(1) as f64
    );
    Ok(())
}

fn prepare<'m>(
    c: &Common,
    model: &'m DreamModel,
    player: String,
    player_config: String,
    rate_hz: f64,
) -> anyhow::Result<Run<'m>> {
    if !(c.temperature.is_finite() && c.temperature > 0.0) {
        anyhow::bail!("--temperature must be > 0, got {}", c.temperature);
    }
    let starts =
        start_states(model, &c.recordings, c.env, c.seed).context("finding start states")?;
    tracing::info!(
        count = starts.len(),
        first = %starts[0].source,
        "start states from real recordings"
    );
    Ok(Run {
        model,
        meta: RunMeta {
            group: c.bus.group.clone(),
            instance: c.bus.instance.clone().unwrap_or_else(|| "dream0".into()),
            model_hash: model.hash().to_string(),
            checkpoint: c.checkpoint.display().to_string(),
            env: c.env,
            player,
            player_config,
            rate_hz,
            temperature: c.temperature,
            steps_per_episode: c.steps,
            seed: c.seed,
            start_sources: starts.iter().map(|s| s.source.clone()).collect(),
            frames: !c.no_frames,
            flush_every: Duration::from_millis(500),
        },
        starts,
        out: c.out.clone(),
    })
}

/// `--check-bus`: the model-version comparison (on the runtime, from this blocking thread).
fn check(c: &Common, model: &DreamModel) -> anyhow::Result<()> {
    if !c.check_bus {
        return Ok(());
    }
    let agreed = tokio::runtime::Handle::current().block_on(serve::check_model_version(
        &c.bus,
        &c.checkpoint.display().to_string(),
        model.hash(),
    ))?;
    if !agreed.is_empty() {
        tracing::info!(?agreed, "world-model services serve the same model");
    }
    Ok(())
}

/// The synthetic player's settings outside their ranges, one line each.
fn synth_ranges(a: &SynthArgs) -> Vec<String> {
    [
        ("--unsafe-rate", a.unsafe_rate),
        ("--brake-prob", a.brake_prob),
        ("--brake", f64::from(a.brake)),
    ]
    .into_iter()
    .filter(|(_, v)| !(0.0..=1.0).contains(v))
    .map(|(flag, v)| format!("{flag} {v}: must be in 0..1"))
    .collect()
}

fn synth_cmd(a: SynthArgs) -> anyhow::Result<()> {
    let c = &a.common;
    let bad = synth_ranges(&a);
    if !bad.is_empty() {
        anyhow::bail!("{}", bad.join("; "));
    }
    let mut model = DreamModel::load(&c.checkpoint)?;
    model.set_grounding(c.grounding);
    check(c, &model)?;
    let cfg = SynthConfig {
        unsafe_rate: a.unsafe_rate,
        brake_prob: a.brake_prob,
        brake: a.brake,
        seed: c.seed,
        ..SynthConfig::default()
    };
    let run = prepare(
        c,
        &model,
        "synthetic".into(),
        serde_json::to_string(&cfg)?,
        a.rate,
    )?;
    let first = next_episode(&c.out);
    if first >= c.episodes {
        println!(
            "{} already holds episodes 0..{first}; nothing to play (raise --episodes)",
            c.out.display()
        );
        return Ok(());
    }
    let t0 = std::time::Instant::now();
    let reports = synth::play(&run, &cfg, c.episodes, a.batch)?;
    let steps: u64 = reports.iter().map(|r| u64::from(r.steps)).sum();
    let unsafe_steps: u64 = reports.iter().map(|r| u64::from(r.unsafe_steps)).sum();
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "played episodes {first}..{} into {}: {steps} steps in {secs:.1} s ({:.0} steps/s), \
         unsafe {:.1} % (target {:.1} %)",
        c.episodes,
        c.out.display(),
        steps as f64 / secs.max(1e-9),
        100.0 * unsafe_steps as f64 / steps.max(1) as f64,
        100.0 * a.unsafe_rate
    );
    Ok(())
}

fn play_cmd(a: PlayArgs, stop: Arc<AtomicBool>) -> anyhow::Result<()> {
    let c = &a.common;
    if !(a.rate > 0.0 && a.rate <= web::MAX_RATE_HZ) {
        anyhow::bail!(
            "--rate must be in (0, {}] steps/s, got {}",
            web::MAX_RATE_HZ,
            a.rate
        );
    }
    let mut model = DreamModel::load(&c.checkpoint)?;
    model.set_grounding(c.grounding);
    check(c, &model)?;
    let run = prepare(
        c,
        &model,
        format!("human:{}", a.labeller),
        serde_json::json!({ "keys": "arrows", "rate_hz": a.rate }).to_string(),
        a.rate,
    )?;
    let w = web::web();
    let addr = SocketAddr::from(([127, 0, 0, 1], a.port));
    let out = c.out.display().to_string();
    let server = tokio::runtime::Handle::current().spawn(web::serve(
        w.router,
        addr,
        stop.clone(),
        move |bound| {
            println!("dream play: open http://{bound}/ (arrows drive, P pauses, R restarts)");
            println!("dream play: D goes to {out}");
        },
    ));
    let report = web::game_loop(
        &run,
        c.episodes,
        a.rate,
        &w.events,
        &w.shown,
        &w.counters,
        &stop,
    );
    stop.store(true, Ordering::Relaxed);
    let served = tokio::runtime::Handle::current().block_on(server);
    let report = report?;
    served??;
    let n = |x: &std::sync::atomic::AtomicU64| x.load(Ordering::Relaxed);
    println!(
        "dream play: {} steps in {} episodes written to {}; ignored {} bad messages, {} unknown \
         keys, {} flooded events; {} page connections",
        report.steps,
        report.episodes.len(),
        c.out.display(),
        n(&w.counters.bad_messages),
        n(&w.counters.unknown_keys),
        n(&w.counters.flooded),
        n(&w.counters.connects)
    );
    Ok(())
}

async fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.cmd {
        Cmd::Synth(a) => tokio::task::spawn_blocking(move || synth_cmd(a)).await?,
        Cmd::Real(a) => tokio::task::spawn_blocking(move || real_cmd(a)).await?,
        Cmd::Repair { files } => {
            for f in files {
                let r = dropj_dream_play::record::repair(&f)
                    .with_context(|| format!("repairing {}", f.display()))?;
                println!(
                    "{}: {} messages, {} steps{}",
                    f.display(),
                    r.messages,
                    r.steps,
                    if r.closed { ", closed as aborted" } else { "" }
                );
            }
            Ok(())
        }
        Cmd::Play(a) => {
            let stop = Arc::new(AtomicBool::new(false));
            let on_signal = stop.clone();
            tokio::spawn(async move {
                if tokio::signal::ctrl_c().await.is_ok() {
                    on_signal.store(true, Ordering::Relaxed);
                }
            });
            tokio::task::spawn_blocking(move || play_cmd(a, stop)).await?
        }
    }
}

const NAME: &str = "dropj-dream-play";

/// `--checkpoint` not readable, `--recordings` missing.
fn input_problems(checkpoint: &std::path::Path, recordings: &[PathBuf]) -> Vec<String> {
    let mut p = Vec::new();
    if let Err(e) = dropj_world_model::checkpoint::read_manifest(checkpoint) {
        p.push(format!(
            "--checkpoint {}: not a readable checkpoint: {e:#}",
            checkpoint.display()
        ));
    }
    for r in recordings.iter().filter(|r| !r.exists()) {
        p.push(format!(
            "--recordings {}: no such file or directory",
            r.display()
        ));
    }
    p
}

impl Common {
    /// The checks of `--check-args` that every playing command shares.
    fn problems(&self) -> Vec<String> {
        let mut p = self.bus.problems();
        p.extend(input_problems(&self.checkpoint, &self.recordings));
        if !(self.temperature.is_finite() && self.temperature > 0.0) {
            p.push(format!("--temperature {}: must be > 0", self.temperature));
        }
        if self.steps == 0 || self.episodes == 0 {
            p.push("--steps and --episodes must be at least 1".into());
        }
        p
    }
}

impl Cli {
    /// What `--check-args` (`dropj validate`) reports, without loading a model or binding a port.
    fn problems(&self) -> Vec<String> {
        match &self.cmd {
            Cmd::Synth(a) => {
                let mut p = a.common.problems();
                p.extend(synth_ranges(a));
                if a.batch == 0 {
                    p.push("--batch 0: must be at least 1".into());
                }
                p
            }
            Cmd::Play(a) => {
                let mut p = a.common.problems();
                if !(a.rate > 0.0 && a.rate <= web::MAX_RATE_HZ) {
                    p.push(format!(
                        "--rate {}: must be in (0, {}] steps/s",
                        a.rate,
                        web::MAX_RATE_HZ
                    ));
                }
                p
            }
            Cmd::Real(a) => {
                let mut p = a.bus.problems();
                p.extend(input_problems(&a.checkpoint, &a.recordings));
                if a.steps == 0 || a.episodes == 0 {
                    p.push("--steps and --episodes must be at least 1".into());
                }
                p
            }
            Cmd::Repair { files } => files
                .iter()
                .filter(|f| !f.is_file())
                .map(|f| format!("{}: no such file", f.display()))
                .collect(),
        }
    }
}

fn main() -> std::process::ExitCode {
    let (args, check) = dropj_bus::app::check_args_mode();
    let cli = Cli::parse_from(args);
    if check {
        return dropj_bus::app::check_report(NAME, &cli.problems());
    }
    dropj_bus::app::main_async(NAME, run(cli))
}
