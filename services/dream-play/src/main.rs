//! `dropj-dream-play` (launched as `dropj dream …`): `synth` plays dream episodes with the
//! synthetic player, headless and unthrottled; `play` serves the browser page on loopback for
//! a person. Argument parsing and printing only; the work is done by the library (the flags
//! and the steps of a session in [`dropj_dream_play::setup`]) and `serve.rs`, the bus module.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

mod serve;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use dropj_bus::BusArgs;
use dropj_dream_play::model::DreamModel;
use dropj_dream_play::record::next_episode;
use dropj_dream_play::setup::{self, Naming, PlayFlags, RealFlags, RunArgs, SynthFlags};
use dropj_dream_play::{synth, web};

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
    #[command(flatten)]
    play: PlayFlags,
}

#[derive(Args, Debug, Clone)]
struct Common {
    #[command(flatten)]
    run: RunArgs,
    /// The group (also names D's topics: `/dropj/<group>/dream-play/<instance>/…`).
    #[command(flatten)]
    bus: BusArgs,
}

#[derive(Args, Debug)]
struct SynthArgs {
    #[command(flatten)]
    common: Common,
    #[command(flatten)]
    synth: SynthFlags,
}

#[derive(Args, Debug)]
struct RealArgs {
    #[command(flatten)]
    real: RealFlags,
    /// The group (names D's topics, as for dream play).
    #[command(flatten)]
    bus: BusArgs,
}

/// D's group and instance, from the bus flags.
fn naming(bus: &BusArgs) -> Naming<'_> {
    Naming {
        group: &bus.group,
        instance: bus.instance.as_deref(),
    }
}

fn real_cmd(a: RealArgs) -> anyhow::Result<()> {
    let r = &a.real;
    let model = r.load_model()?;
    let meta = r.meta(&model, naming(&a.bus))?;
    let first = next_episode(&r.out);
    if let Some(line) = setup::nothing_left(&r.out, first, r.episodes, "write") {
        println!("{line}");
        return Ok(());
    }
    let bar = indicatif::ProgressBar::new(r.episodes - first).with_style(
        indicatif::ProgressStyle::with_template(
            "{msg} [{bar:30}] {pos}/{len} episodes, {eta} left",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_message("encoding real episodes");
    let t0 = std::time::Instant::now();
    let reports = r.write(&model, &meta, |done| bar.set_position(done))?;
    bar.finish_and_clear();
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "{}",
        setup::real_summary(first, r.episodes, &r.out, &reports, secs)
    );
    Ok(())
}

/// The model of a playing command, checked against the group's world-model services when
/// `--check-bus` asks (on the runtime, from this blocking thread).
fn load_model(c: &Common) -> anyhow::Result<DreamModel> {
    let model = c.run.load_model()?;
    if c.run.check_bus {
        let agreed = tokio::runtime::Handle::current().block_on(serve::check_model_version(
            &c.bus,
            &c.run.checkpoint.display().to_string(),
            model.hash(),
        ))?;
        if !agreed.is_empty() {
            tracing::info!(?agreed, "world-model services serve the same model");
        }
    }
    Ok(model)
}

fn synth_cmd(a: SynthArgs) -> anyhow::Result<()> {
    let (c, s) = (&a.common.run, &a.synth);
    s.check()?;
    let model = load_model(&a.common)?;
    let cfg = s.config(c.seed);
    let config = serde_json::to_string(&cfg)?;
    let run = c.prepare(
        &model,
        naming(&a.common.bus),
        "synthetic".into(),
        config,
        s.rate,
    )?;
    let first = next_episode(&c.out);
    if let Some(line) = setup::nothing_left(&c.out, first, c.episodes, "play") {
        println!("{line}");
        return Ok(());
    }
    let t0 = std::time::Instant::now();
    let reports = synth::play(&run, &cfg, c.episodes, s.batch)?;
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "{}",
        setup::synth_summary(first, c.episodes, &c.out, &reports, secs, s.unsafe_rate)
    );
    Ok(())
}

fn play_cmd(a: PlayArgs, stop: Arc<AtomicBool>) -> anyhow::Result<()> {
    let (c, p) = (&a.common.run, &a.play);
    p.check()?;
    let model = load_model(&a.common)?;
    let (player, config) = p.player();
    let run = c.prepare(&model, naming(&a.common.bus), player, config, p.rate)?;
    let w = web::web();
    let addr = SocketAddr::from(([127, 0, 0, 1], p.port));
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
        p.rate,
        &w.events,
        &w.shown,
        &w.counters,
        &stop,
    );
    stop.store(true, Ordering::Relaxed);
    let served = tokio::runtime::Handle::current().block_on(server);
    let report = report?;
    served??;
    println!("{}", setup::play_summary(&report, &c.out, &w.counters));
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
                println!("{}", setup::repair_summary(&f, &r));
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

impl Common {
    /// The checks of `--check-args` that every playing command shares.
    fn problems(&self) -> Vec<String> {
        let mut p = self.bus.problems();
        p.extend(self.run.problems());
        p
    }
}

impl Cli {
    /// What `--check-args` (`dropj validate`) reports, without loading a model or binding a port.
    fn problems(&self) -> Vec<String> {
        match &self.cmd {
            Cmd::Synth(a) => {
                let mut p = a.common.problems();
                p.extend(a.synth.problems());
                p
            }
            Cmd::Play(a) => {
                let mut p = a.common.problems();
                p.extend(a.play.problems());
                p
            }
            Cmd::Real(a) => {
                let mut p = a.bus.problems();
                p.extend(a.real.problems());
                p
            }
            Cmd::Repair { files } => setup::repair_problems(files),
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
