//! `dropj-simulator`: the simulator service and its tools. `collect` plays the scripted driver
//! (or the driver mix) into an MCAP recording, `coverage` prints what a recording covers, `serve` answers lockstep `reset`/`step` queries for several envs (or,
//! with `--realtime`, runs a 50 Hz loop publishing obs/telemetry/episode and holding the latest
//! `action`), `play` serves keyboard play in the browser on loopback. Domain logic lives in the
//! library; this file only parses arguments and wires the bus.

use anyhow::Context;
use clap::{Parser, Subcommand};
use dropj_bus::{Bus, BusArgs};
use dropj_protocol::msg::sim::{SimReset, SimResetReply, SimStep, SimStepReply};
use dropj_protocol::msg::{CarAction, CarTelemetry, EpisodeEvent, Image};
use dropj_protocol::topics;
use dropj_simulator::collect::{CollectPlan, DriverKind, collect};
use dropj_simulator::coverage::coverage_of;
use dropj_simulator::driver::DriverConfig;
use dropj_simulator::lockstep::{Lockstep, Realtime};
use dropj_simulator::mix::MixConfig;
use dropj_simulator::{EnvKind, SimConfig};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::Mutex;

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

fn mix_config(path: Option<&PathBuf>) -> anyhow::Result<MixConfig> {
    match path {
        Some(p) => toml::from_str(
            &std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
        )
        .with_context(|| format!("parsing {}", p.display())),
        None => Ok(MixConfig::default()),
    }
}

fn driver_kind(name: &str) -> anyhow::Result<DriverKind> {
    DriverKind::parse(name).with_context(|| format!("unknown driver `{name}` (scripted, mix)"))
}

fn sim_config(env: &str, path: Option<&PathBuf>) -> anyhow::Result<SimConfig> {
    let kind = EnvKind::parse(env)
        .with_context(|| format!("unknown env `{env}` (cr, ocr-chuck, ocr-cars)"))?;
    let mut cfg = match path {
        Some(p) => SimConfig::from_toml(
            &std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
        )
        .with_context(|| format!("parsing {}", p.display()))?,
        None => SimConfig::default(),
    };
    cfg.kind = kind;
    Ok(cfg)
}

impl Cli {
    /// What `--check-args` reports (`dropj validate` runs it): the env and config file, the
    /// bus flags, the counts and addresses — without starting anything.
    fn problems(&self) -> Vec<String> {
        let mut p = Vec::new();
        let env_config = match &self.cmd {
            Cmd::Collect { env, config, .. } | Cmd::Serve { env, config, .. } => {
                Some((env, config.as_ref()))
            }
            Cmd::Play { env, .. } => Some((env, None)),
            Cmd::Coverage { .. } => None,
        };
        if let Some((env, config)) = env_config
            && let Err(e) = sim_config(env, config)
        {
            p.push(format!("{e:#}"));
        }
        match &self.cmd {
            Cmd::Collect {
                driver,
                mix_config: mc,
                ..
            } => {
                if let Err(e) = driver_kind(driver) {
                    p.push(format!("{e:#}"));
                }
                if let Err(e) = mix_config(mc.as_ref()) {
                    p.push(format!("{e:#}"));
                }
            }
            Cmd::Coverage { paths, window, .. } => {
                for path in paths.iter().filter(|p| !p.exists()) {
                    p.push(format!("{} does not exist", path.display()));
                }
                if *window < 2 {
                    p.push("--window must be at least 2".into());
                }
            }
            Cmd::Serve { envs, bus, .. } => {
                p.extend(bus.problems());
                if *envs == 0 {
                    p.push("--envs 0: serve at least one env".into());
                }
            }
            Cmd::Play { bind, .. } if bind.parse::<std::net::SocketAddr>().is_err() => {
                p.push(format!("--bind `{bind}` is not a <ip>:<port> address"));
            }
            _ => {}
        }
        p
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
            driver: driver_name,
            mix_config: mix_path,
            report,
        } => {
            let sim = sim_config(&env, config.as_ref())?;
            let driver_kind = driver_kind(&driver_name)?;
            let mix = mix_config(mix_path.as_ref())?;
            let mut driver = DriverConfig::default();
            if let Some(r) = excursions_per_min {
                driver.excursions_per_min = r;
            }
            let plan = CollectPlan {
                sim,
                driver_kind,
                driver,
                mix,
                episodes,
                seed,
                group: "collect".into(),
                instance: "sim0".into(),
            };
            let path = out.join(format!("{env}-s{seed}-n{episodes}.mcap"));
            let bar = indicatif::ProgressBar::new(episodes as u64);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:40} {pos}/{len} episodes {msg} [{elapsed_precise} < {eta}]",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            let path2 = path.clone();
            let summary = tokio::task::spawn_blocking(move || {
                collect(&plan, &path2, |_, m| {
                    bar.set_message(format!(
                        "return {:.0} grass {:.2}",
                        m.episode_return,
                        m.grass_rate()
                    ));
                    bar.inc(1);
                })
            })
            .await??;
            let per_topic: Vec<String> = summary
                .topic_counts
                .iter()
                .map(|(topic, n)| format!("{n} on {topic}"))
                .collect();
            println!(
                "wrote {} ({} messages, {:.1} MB, {:.1} s simulated): {}",
                summary.path.display(),
                summary.message_count,
                summary.size_bytes as f64 / 1e6,
                (summary.end_ns - summary.start_ns) as f64 / 1e9,
                per_topic.join(", ")
            );
            if report {
                let path = summary.path.clone();
                let r =
                    tokio::task::spawn_blocking(move || coverage_of(&[path], 15, 0.2)).await??;
                print!("{r}");
            }
            Ok(())
        }
        Cmd::Coverage {
            paths,
            window,
            tolerance,
            json,
        } => {
            let r = tokio::task::spawn_blocking(move || coverage_of(&paths, window, tolerance))
                .await??;
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                print!("{r}");
            }
            Ok(())
        }
        Cmd::Serve {
            env,
            envs,
            realtime,
            seed,
            config,
            bus,
        } => {
            let cfg = sim_config(&env, config.as_ref())?;
            let bus = Bus::open("simulator", &bus).await?;
            if realtime {
                serve_realtime(&bus, cfg, seed).await
            } else {
                serve_lockstep(&bus, cfg, envs).await
            }
        }
        Cmd::Play {
            env,
            bind,
            seed,
            view_px,
        } => {
            let cfg = sim_config(&env, None)?;
            let listener = tokio::net::TcpListener::bind(&bind)
                .await
                .with_context(|| format!("binding {bind}"))?;
            println!("play at http://{} (arrow keys)", listener.local_addr()?);
            let (state, _stop) = dropj_simulator::play::start_sim(cfg, seed, view_px);
            dropj_simulator::play::serve(listener, state).await?;
            Ok(())
        }
    }
}

async fn serve_lockstep(bus: &Bus, cfg: SimConfig, envs: usize) -> anyhow::Result<()> {
    let ls = Arc::new(Mutex::new(Lockstep::new(&cfg, envs)));
    let reset_key = bus.addr().topic(topics::sim::RESET);
    let step_key = bus.addr().topic(topics::sim::STEP);
    let resets = bus.serve::<SimReset, SimResetReply>(&reset_key).await?;
    let steps = bus.serve::<SimStep, SimStepReply>(&step_key).await?;
    tracing::info!(%reset_key, %step_key, envs, env_id = cfg.kind.env_id(), "lockstep simulator ready");
    let ls2 = ls.clone();
    let reset_task = tokio::spawn(async move {
        while let Some(inc) = resets.next().await {
            let res = ls2.lock().await.reset(&inc.req);
            let sent = match res {
                Ok(rep) => inc.reply(&rep).await,
                Err(e) => {
                    tracing::warn!("reset refused: {e}");
                    inc.reply_err(&e.to_string()).await
                }
            };
            if let Err(e) = sent {
                tracing::warn!("reply failed: {e}");
            }
        }
    });
    while let Some(inc) = steps.next().await {
        let res = ls.lock().await.step(&inc.req);
        let sent = match res {
            Ok(rep) => inc.reply(&rep).await,
            Err(e) => {
                let n = ls.lock().await.rejections.total();
                if n.is_power_of_two() {
                    tracing::warn!(rejected = n, "step refused: {e}");
                }
                inc.reply_err(&e.to_string()).await
            }
        };
        if let Err(e) = sent {
            tracing::warn!("reply failed: {e}");
        }
    }
    reset_task.abort();
    Ok(())
}

async fn serve_realtime(bus: &Bus, cfg: SimConfig, seed: u64) -> anyhow::Result<()> {
    let obs = bus.publisher::<Image>(topics::sim::OBS).await?;
    let tel = bus
        .publisher::<CarTelemetry>(topics::sim::TELEMETRY)
        .await?;
    let ep = bus.publisher::<EpisodeEvent>(topics::sim::EPISODE).await?;
    let view = bus.publisher::<Image>(topics::sim::VIEW).await?;
    let actions = bus
        .subscribe::<CarAction>(&bus.addr().topic(topics::sim::ACTION.name))
        .await?;
    let rt = Arc::new(Mutex::new(Realtime::new(&cfg)));
    let rt2 = rt.clone();
    tokio::spawn(async move {
        while let Some(a) = actions.recv().await {
            let mut r = rt2.lock().await;
            if let Err(e) = r.set_action(a.msg) {
                let n = r.rejections.total();
                if n.is_power_of_two() {
                    tracing::warn!(rejected = n, "action refused: {e}");
                }
            }
        }
    });
    tracing::info!(base = %bus.addr().base(), env_id = cfg.kind.env_id(), "real-time simulator at 50 Hz");
    let mut clock = tokio::time::interval(Duration::from_secs_f32(cfg.dt_secs));
    clock.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut tick_no = 0u64;
    loop {
        clock.tick().await;
        let (out, big) = {
            let mut r = rt.lock().await;
            let out = r.tick(seed)?;
            // The large view for people at 10 Hz.
            let big = tick_no
                .is_multiple_of(5)
                .then(|| r.env().render_view(512))
                .flatten();
            (out, big)
        };
        tick_no += 1;
        for e in &out.events {
            ep.put(e).await?;
        }
        if let Some(o) = &out.obs {
            obs.put(o).await?;
            if let Some(f) = big {
                view.put(&dropj_simulator::record::image(
                    &f,
                    o.header.stamp.as_nanos(),
                    0,
                ))
                .await?;
            }
        }
        if let Some(t) = &out.telemetry {
            tel.put(t).await?;
        }
    }
}
