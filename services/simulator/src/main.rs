//! `dropj-simulator`: the simulator service and its tools. `collect` plays the scripted driver
//! (or the driver mix) into an MCAP recording, `coverage` prints what a recording covers,
//! `serve` answers lockstep `reset`/`step` queries for several envs (or, with `--realtime`, runs
//! a 50 Hz loop publishing obs/telemetry/episode and holding the latest `action`), `play` serves
//! keyboard play in the browser on loopback. Domain logic lives in the library (what the
//! arguments mean in [`dropj_simulator::setup`]); this file only parses arguments, and
//! `serve.rs` wires the bus.

mod serve;

use anyhow::Context;
use clap::{Parser, Subcommand};
use dropj_bus::{Bus, BusArgs};
use dropj_simulator::collect::collect;
use dropj_simulator::coverage::coverage_of;
use dropj_simulator::setup::{self, CollectArgs};
use std::path::PathBuf;

/// Car Racing / Obstacle Car Racing simulator of dropj.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Record driver episodes to an MCAP file (headless "real-world" data).
    ///
    /// `--driver scripted` (the default) is the scripted driver alone: it follows the road with
    /// keyboard-like keys and rarely leaves it. `--driver mix` layers seeded behaviours on it so
    /// that the data shows what the MPC's candidates do: hard steer held 5-25 steps, braking
    /// bursts, coasting, weaving, partial throttle, and excursions onto the grass with recovery
    /// (about 15-30 % off-road steps). `--report` prints the coverage figures afterwards.
    Collect {
        /// Environment: cr, ocr-chuck or ocr-cars.
        #[arg(long, default_value = "cr")]
        env: String,
        /// Episodes to record.
        #[arg(long, default_value_t = 10)]
        episodes: u32,
        /// Output folder (the file is `<env>-s<seed>-n<episodes>.mcap`).
        #[arg(long, default_value = "data/collect")]
        out: PathBuf,
        /// Seed of the first episode (episode k uses seed + k).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// A SimConfig TOML file (its `kind` is replaced by --env).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Deliberate grass excursions per simulated minute (scripted driver only).
        #[arg(long)]
        excursions_per_min: Option<f32>,
        /// Driver: `scripted` or `mix`.
        #[arg(long, default_value = "scripted")]
        driver: String,
        /// A MixConfig TOML file for `--driver mix` (behaviour rates and weights, hold and
        /// grass lengths, share of analogue-input episodes).
        #[arg(long)]
        mix_config: Option<PathBuf>,
        /// Print the coverage figures of the new recording (as the `coverage` command does).
        #[arg(long)]
        report: bool,
    },
    /// Coverage figures of recordings: off-road share, steer/gas/brake histograms, runs of hard
    /// steering by length, braking share, and how often each of the MPC's 15 candidate patterns
    /// (6 constant, 9 two-stage, over its 15-step horizon) appears in the data.
    Coverage {
        /// MCAP files or directories of them.
        #[arg(required = true)]
        paths: Vec<PathBuf>,
        /// Window length of the candidate patterns (the planner's horizon).
        #[arg(long, default_value_t = 15)]
        window: usize,
        /// Per-component tolerance of a step matching a candidate action.
        #[arg(long, default_value_t = 0.2)]
        tolerance: f32,
        /// Print JSON instead of the text table.
        #[arg(long)]
        json: bool,
    },
    /// Serve the simulator on the bus (lockstep queryables, or a 50 Hz real-time loop).
    Serve {
        /// Environment: cr, ocr-chuck or ocr-cars.
        #[arg(long, default_value = "cr")]
        env: String,
        /// Environments in this process (lockstep mode).
        #[arg(long, default_value_t = 1)]
        envs: usize,
        /// Real-time mode: 50 Hz clock, publishes obs/telemetry/episode, holds the latest action.
        #[arg(long)]
        realtime: bool,
        /// Seed of the first real-time episode.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// A SimConfig TOML file (its `kind` is replaced by --env).
        #[arg(long)]
        config: Option<PathBuf>,
        #[command(flatten)]
        bus: BusArgs,
    },
    /// Keyboard play in the browser (arrow keys), served on loopback.
    Play {
        /// Environment: cr, ocr-chuck or ocr-cars.
        #[arg(long, default_value = "cr")]
        env: String,
        /// Address to bind (loopback by default).
        #[arg(long, default_value = "127.0.0.1:8765")]
        bind: String,
        /// Seed of the first episode.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Side of the view, px.
        #[arg(long, default_value_t = 512)]
        view_px: u32,
    },
}

/// A refused argument as `--check-args` prints it: the message and its causes.
fn problem<T>(r: Result<T, setup::SetupError>) -> Option<String> {
    r.err().map(|e| format!("{:#}", anyhow::Error::from(e)))
}

impl Cli {
    /// What `--check-args` reports (`dropj validate` runs it): the env and config file, the
    /// bus flags, the counts and addresses — without starting anything.
    fn problems(&self) -> Vec<String> {
        match &self.cmd {
            Cmd::Collect {
                env,
                config,
                driver,
                mix_config,
                ..
            } => [
                problem(setup::sim_config(env, config.as_deref())),
                problem(setup::driver_kind(driver)),
                problem(setup::mix_config(mix_config.as_deref())),
            ]
            .into_iter()
            .flatten()
            .collect(),
            Cmd::Coverage { paths, window, .. } => setup::coverage_problems(paths, *window),
            Cmd::Serve {
                env,
                config,
                envs,
                bus,
                ..
            } => {
                let mut p: Vec<String> = problem(setup::sim_config(env, config.as_deref()))
                    .into_iter()
                    .collect();
                p.extend(bus.problems());
                if *envs == 0 {
                    p.push("--envs 0: serve at least one env".into());
                }
                p
            }
            Cmd::Play { env, bind, .. } => problem(setup::sim_config(env, None))
                .into_iter()
                .chain(setup::bind_problem(bind))
                .collect(),
        }
    }
}

fn main() -> std::process::ExitCode {
    let (args, check) = dropj_bus::app::check_args_mode();
    let cli = Cli::parse_from(args);
    if check {
        return dropj_bus::app::check_report("dropj-simulator", &cli.problems());
    }
    dropj_bus::app::main_async("dropj-simulator", run(cli))
}

async fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.cmd {
        Cmd::Collect {
            env,
            episodes,
            out,
            seed,
            config,
            excursions_per_min,
            driver,
            mix_config,
            report,
        } => {
            let args = CollectArgs {
                env,
                episodes,
                out,
                seed,
                config,
                excursions_per_min,
                driver,
                mix_config,
            };
            run_collect(&args, report).await
        }
        Cmd::Coverage {
            paths,
            window,
            tolerance,
            json,
        } => run_coverage(paths, window, tolerance, json).await,
        Cmd::Serve {
            env,
            envs,
            realtime,
            seed,
            config,
            bus,
        } => {
            let cfg = setup::sim_config(&env, config.as_deref())?;
            let bus = Bus::open("simulator", &bus).await?;
            if realtime {
                serve::serve_realtime(&bus, cfg, seed).await
            } else {
                serve::serve_lockstep(&bus, cfg, envs).await
            }
        }
        Cmd::Play {
            env,
            bind,
            seed,
            view_px,
        } => run_play(&env, &bind, seed, view_px).await,
    }
}

/// `collect`: plays the plan into its file with a progress bar, prints what was written and,
/// with `--report`, the coverage figures of the new recording.
async fn run_collect(args: &CollectArgs, report: bool) -> anyhow::Result<()> {
    let plan = args.plan()?;
    let path = args.path();
    let bar = indicatif::ProgressBar::new(plan.episodes as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} episodes {msg} [{elapsed_precise} < {eta}]",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let summary = tokio::task::spawn_blocking(move || {
        collect(&plan, &path, |_, m| {
            bar.set_message(format!(
                "return {:.0} grass {:.2}",
                m.episode_return,
                m.grass_rate()
            ));
            bar.inc(1);
        })
    })
    .await??;
    println!("{}", setup::summary_line(&summary));
    if report {
        let path = summary.path.clone();
        let r = tokio::task::spawn_blocking(move || setup::collect_report(path)).await??;
        print!("{r}");
    }
    Ok(())
}

/// `coverage`: the figures of the recordings, as a table or JSON.
async fn run_coverage(
    paths: Vec<PathBuf>,
    window: usize,
    tolerance: f32,
    json: bool,
) -> anyhow::Result<()> {
    let r = tokio::task::spawn_blocking(move || coverage_of(&paths, window, tolerance)).await??;
    if json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print!("{r}");
    }
    Ok(())
}

/// `play`: keyboard play in the browser at `bind` until the process ends.
async fn run_play(env: &str, bind: &str, seed: u64, view_px: u32) -> anyhow::Result<()> {
    let cfg = setup::sim_config(env, None)?;
    let listener = tokio::net::TcpListener::bind(bind)
        .await
        .with_context(|| format!("binding {bind}"))?;
    println!("play at http://{} (arrow keys)", listener.local_addr()?);
    let (state, _stop) = dropj_simulator::play::start_sim(cfg, seed, view_px);
    dropj_simulator::play::serve(listener, state).await?;
    Ok(())
}
