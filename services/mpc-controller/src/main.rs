//! `dropj-mpc` (launched as `dropj mpc …` and `dropj eval …`): `eval` drives seeded episodes of
//! MPC and the baselines (constant, random, the simulator's scripted driver) against a lockstep
//! simulator, records them to MCAP and writes the comparison table and box plots; `run` deploys
//! a policy in real time at the simulator's 50 Hz with the watchdog. Arguments and printing
//! only; the bus lives in `serve.rs`, the bookkeeping in the library.

mod serve;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use dropj_bus::BusArgs;
use dropj_mpc_controller::diagnose::{self, DiagnosedMpc, Oracle, PlanSpec, ShadowedEnv};
use dropj_mpc_controller::eval::{self, EnvClient, EpisodeRecorder, EpisodeResult, Method};
use dropj_mpc_controller::policy::{Constant, Policy, UniformRandom};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};
use std::sync::Arc;
use std::time::{Duration, Instant};

const NAME: &str = "dropj-mpc";

/// Model-predictive control through the world model and the learned reward: evaluation against
/// the lockstep simulator (`eval`) and real-time deployment over the bus (`run`).
#[derive(Parser, Debug)]
#[command(name = "dropj-mpc", version)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Evaluate methods on seeded tracks: each method drives the same tracks of a lockstep
    /// simulator (started here unless --connect), every run is recorded to MCAP, and one
    /// comparison table (markdown + CSV, with the paper's significance tests) and box plots
    /// are written to --out. The baselines constant [0, 0.2, 0], uniform random and the
    /// simulator's scripted driver are always in the table.
    Eval(EvalArgs),
    /// Deploy in real time: subscribe to the simulator's `obs`, publish `action` for each
    /// observation; a watchdog publishes the safe action (no gas, brake) when no fresh
    /// observation arrived within two control periods or a plan missed its deadline.
    Run(RunArgs),
}

#[derive(Args, Debug, Clone)]
struct Models {
    /// World-model checkpoint directory (needed by the `mpc` method).
    #[arg(long)]
    wm: Option<PathBuf>,
    /// Reward-model checkpoint directory (needed by the `mpc` method).
    #[arg(long)]
    reward: Option<PathBuf>,
    /// Accept a reward model trained on another world model (its manifest names another
    /// content hash). For experiments only.
    #[arg(long)]
    allow_wm_mismatch: bool,
    /// Seed of the planner's candidate sampling and of the random policy. Each episode's
    /// stream derives from it and the track's seed, so a track is driven the same whichever
    /// tracks run with it (`--seeds 1` and `--seeds 0..4` give track 1 the same episode).
    #[arg(long, default_value_t = 0)]
    policy_seed: u64,
    /// Replan every R steps (the paper: 4; 1 plans on every step, an option beyond the paper).
    #[arg(long, default_value_t = 4)]
    replan_every: usize,
    /// Planning horizon H (default: 15 for a preference model, 25 for a sparse one).
    #[arg(long)]
    horizon: Option<usize>,
    /// The planner: `paper` (the 15 candidates of the reference) or `cem` (the cross-entropy
    /// method over the same horizon, an option beyond the paper).
    #[arg(long, default_value = "paper")]
    planner: String,
    /// Ensemble pessimism κ (beyond the paper): each step scores the reward ensemble's mean
    /// less κ times its members' standard deviation, so that states the labels never covered
    /// score lower; 0 is the paper's mean.
    #[arg(long, default_value_t = 0.0)]
    pessimism: f32,
    /// Tie tolerance ε (beyond the paper): a candidate whose score is within ε of the best counts
    /// as tied, and ties go to the first candidate, the constant [0, 0.2, 0] (the paper: exact
    /// ties only, 0). With labels that rank safety and not speed, the learned reward's small
    /// differences between safe futures are noise; ε lets the planner keep the full-gas straight
    /// unless the reward sees it as clearly worse. In units of the summed reward.
    #[arg(long, default_value_t = 0.0)]
    tie_tolerance: f32,
    /// Agreement tie rule (beyond the paper): the winner must also beat the first candidate, the
    /// constant [0, 0.2, 0], in each reward member's own summed score; where one member scores
    /// the first candidate at least as high, the members disagree that leaving it is better,
    /// and the first candidate is taken. Unlike --tie-tolerance it needs no unit: members whose
    /// seeds put their rewards on different scales still agree or not. Preference ensembles
    /// only (a sparse classifier has no members). Measured on one demo's labels it drove
    /// faster and left the road more, like a larger --tie-tolerance (the crate README).
    #[arg(long)]
    tie_agreement: bool,
    /// Brake margin (beyond the paper): a winner whose first action brakes must beat the best
    /// candidate whose first action does not by more than this, else that one is taken. D's
    /// synthetic player never brakes, so what a reward learnt from it makes of the slower
    /// states a brake leads to is extrapolation, and a safety-only reward tends to like them:
    /// the car crawls. In units of the summed reward, like --tie-tolerance; 0 (the paper): no
    /// margin. Measured on four demo world models with three reward seeds each, 0.1 met issue
    /// 14's bar over 20 tracks in 8 cases of 12 (0: 6, 0.2: 3), but on a fifth world model
    /// it left the road on 25 % of the steps, against 5.9 % without (the crate README).
    #[arg(long, default_value_t = 0.0)]
    brake_margin: f32,
    /// Reset the world model's (c, h) every this many steps (the paper: 50). The MDN-RNN was
    /// trained on sequences that start from the zero state; a reset keeps it near them.
    #[arg(long, default_value_t = dropj_mpc_controller::candidates::RESET_EVERY)]
    reset_every: usize,
    /// Warm start W (beyond the paper): at a reset, run the LSTM from zero over the last W
    /// observed (μ, a) of the episode instead of planning from the zero state, which knows
    /// nothing of the car's speed (the frames alone do not show it). 0 is the paper's reset.
    #[arg(long, default_value_t = 0)]
    warm_start: usize,
}

impl Models {
    /// The planner settings these flags ask for.
    fn planner(&self) -> Result<dropj_mpc_controller::policy::PlannerOptions, String> {
        let cem = match self.planner.as_str() {
            "paper" => false,
            "cem" => true,
            p => return Err(format!("--planner {p}: paper or cem")),
        };
        if self.replan_every == 0 {
            return Err("--replan-every 0: at least 1".into());
        }
        if self.horizon == Some(0) {
            return Err("--horizon 0: at least 1".into());
        }
        if !(self.pessimism.is_finite() && self.pessimism >= 0.0) {
            return Err(format!(
                "--pessimism {}: a number of standard deviations, 0 or more",
                self.pessimism
            ));
        }
        if !(self.tie_tolerance.is_finite() && self.tie_tolerance >= 0.0) {
            return Err(format!(
                "--tie-tolerance {}: a score difference, 0 or more",
                self.tie_tolerance
            ));
        }
        if !(self.brake_margin.is_finite() && self.brake_margin >= 0.0) {
            return Err(format!(
                "--brake-margin {}: a score difference, 0 or more",
                self.brake_margin
            ));
        }
        if self.reset_every == 0 {
            return Err("--reset-every 0: at least 1".into());
        }
        Ok(dropj_mpc_controller::policy::PlannerOptions {
            seed: self.policy_seed,
            allow_wm_mismatch: self.allow_wm_mismatch,
            replan_every: self.replan_every,
            horizon: self.horizon,
            cem,
            pessimism: self.pessimism,
            tie_tolerance: self.tie_tolerance,
            tie_agreement: self.tie_agreement,
            brake_margin: self.brake_margin,
            reset_every: self.reset_every,
            warm_start: self.warm_start,
        })
    }
}

#[derive(Args, Debug)]
struct EvalArgs {
    #[command(flatten)]
    models: Models,
    /// Environment: cr, ocr-chuck or ocr-cars.
    #[arg(long, default_value = "cr")]
    env: String,
    /// Track seeds: `0..9` (both ends included: ten tracks), `0..=9`, or a list `0,3,7`.
    #[arg(long, default_value = "0..9")]
    seeds: String,
    /// Methods to evaluate (comma-separated): mpc, constant, random, driver, oracle (with
    /// --diagnose), pixel-rule. Default: mpc when --wm and --reward are given. The baselines
    /// are added in any case. pixel-rule (beyond the paper, needs --wm only) is the same
    /// planner through the world model, each dream step scored −1 when its decoded frame
    /// shows a hazard to the synthetic labeller's eyes (the --sight-* flags) and 0 otherwise:
    /// how a reward that had learnt exactly the rule of labels calling two safe clips equal
    /// would drive.
    #[arg(long, value_delimiter = ',')]
    method: Vec<String>,
    /// How the pixel-rule method reads a decoded frame (the labeller's flags and defaults;
    /// --sight-frames and --sight-max-shift do not apply: rows are read one at a time).
    #[command(flatten, next_help_heading = "Pixel rule (--method pixel-rule)")]
    sight: dropj_vision::sight::Sight,
    /// Output folder: table.md, episodes.csv, summary.csv, box-*.png, recordings/*.mcap.
    #[arg(long, default_value = "runs/eval")]
    out: PathBuf,
    /// Endpoint of a running lockstep simulator (e.g. tcp/127.0.0.1:7447); without it a
    /// `dropj-simulator serve` is started on a free loopback port and ended afterwards.
    #[arg(long)]
    connect: Option<String>,
    /// The group of the simulator (with --connect).
    #[arg(long, default_value = "eval")]
    group: String,
    /// The simulator's instance name (with --connect).
    #[arg(long, default_value = "sim0")]
    sim_instance: String,
    /// Seconds a lockstep request may take before the simulator counts as gone (waiting for a
    /// simulator to come up takes up to twice this, at least 20 s for one started here).
    #[arg(long, default_value_t = 10.0)]
    timeout_secs: f64,
    /// Cut every episode after this many steps (quick checks; the paper runs until the
    /// simulator ends the episode, 1000 steps or out of the playfield).
    #[arg(long)]
    max_steps: Option<u32>,
    /// Diagnostics that separate planner, world model and reward, printed after the table and
    /// written to diagnose.md, diagnose.csv (per mpc episode) and diagnose-replans.csv in
    /// --out. An in-process copy of the simulator (same seeded track and config) is stepped
    /// beside the bus simulator and checked against it step by step; its snapshots give the
    /// true H-step future of any candidate. (1) Oracle MPC: an extra method row `oracle`, the
    /// same planner (the 15 candidates, H, replan every R) with the simulator itself as the
    /// model, each candidate scored by the simulator's own step rewards (the return this table
    /// reports; see --oracle-grass-penalty): the planner's upper bound on the same seeds.
    /// (2) Planning fidelity of the world model: at every k-th replan of mpc
    /// (--diagnose-every), Spearman ρ between the candidates' dream scores and their true
    /// scores, how often the dream's pick is the true best / in the true top 3, and the true
    /// score it gives up. (3) Reward fidelity: on the same rollouts, Σ r̂ of the real states
    /// (real frames encoded by the world model's VAE, (c, h) advanced along the real actions)
    /// against the true scores (ρ per replan, averaged per episode). Needs --planner paper.
    #[arg(long)]
    diagnose: bool,
    /// With --diagnose: diagnose every k-th replan of mpc (1 = every replan; each costs S·H
    /// rendered simulator steps and as many VAE encodes).
    #[arg(long, default_value_t = diagnose::DEFAULT_EVERY)]
    diagnose_every: usize,
    /// With --diagnose: an extra penalty per off-road step (the flag the grass rate counts) in
    /// the oracle's and the true scores, on top of the simulator's own −1 (0: the simulator's
    /// reward alone).
    #[arg(long, default_value_t = 0.0)]
    oracle_grass_penalty: f64,
    /// With --diagnose: the oracle's planning horizon (default: the mpc's H, so that the oracle
    /// is the same planner; a longer one shows what the horizon alone costs).
    #[arg(long)]
    oracle_horizon: Option<usize>,
}

#[derive(Args, Debug)]
struct RunArgs {
    #[command(flatten)]
    models: Models,
    /// Environment the planner's candidates are for: cr, ocr-chuck or ocr-cars.
    #[arg(long, default_value = "cr")]
    env: String,
    /// Policy: mpc (default; needs --wm and --reward), constant or random.
    #[arg(long, default_value = "mpc")]
    method: String,
    /// The simulator instance to drive.
    #[arg(long, default_value = "sim0")]
    sim_instance: String,
    /// Control rate, Hz (the simulator's real-time rate).
    #[arg(long, default_value_t = 50.0)]
    rate: f64,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    duration_secs: Option<f64>,
    /// Fault injection for tests: every plan takes this much longer (ms).
    #[arg(long, hide = true, default_value_t = 0)]
    inject_plan_delay_ms: u64,
    /// Publish the best candidate's dream at most this often, Hz (0: never).
    #[arg(long, default_value_t = 2.0)]
    dream_hz: f64,
    #[command(flatten)]
    bus: BusArgs,
}

impl Models {
    fn problems(&self, needed: bool) -> Vec<String> {
        let mut p = Vec::new();
        if let Err(e) = self.planner() {
            p.push(e);
        }
        match (&self.wm, &self.reward) {
            (Some(wm), Some(rw)) => {
                if let Err(e) = dropj_world_model::checkpoint::read_manifest(wm) {
                    p.push(format!(
                        "--wm {}: not a readable world-model checkpoint: {e}",
                        wm.display()
                    ));
                }
                if let Err(e) = dropj_reward_trainer::checkpoint::read_manifest(rw) {
                    p.push(format!(
                        "--reward {}: not a readable reward checkpoint: {e}",
                        rw.display()
                    ));
                }
            }
            _ if needed => p.push("the mpc method needs --wm and --reward".into()),
            _ => {}
        }
        p
    }
}

fn env_ok(env: &str) -> Option<String> {
    (!["cr", "ocr-chuck", "ocr-cars"].contains(&env))
        .then(|| format!("--env {env}: one of cr, ocr-chuck, ocr-cars"))
}

impl EvalArgs {
    fn methods(&self) -> anyhow::Result<Vec<Method>> {
        let mut asked: Vec<Method> = self
            .method
            .iter()
            .filter(|m| !m.trim().is_empty())
            .map(|m| Method::parse(m))
            .collect::<Result<_, _>>()?;
        if asked.is_empty() && self.models.wm.is_some() && self.models.reward.is_some() {
            asked.push(Method::Mpc);
        }
        if self.diagnose && !asked.contains(&Method::Oracle) {
            asked.push(Method::Oracle);
        }
        Ok(Method::with_baselines(&asked))
    }

    fn problems(&self) -> Vec<String> {
        let mut p = Vec::new();
        let methods = match self.methods() {
            Ok(m) => m,
            Err(e) => {
                p.push(format!("--method: {e}"));
                Vec::new()
            }
        };
        p.extend(self.models.problems(methods.contains(&Method::Mpc)));
        if methods.contains(&Method::PixelRule) && self.models.wm.is_none() {
            p.push("the pixel-rule method needs --wm".into());
        }
        if let Err(e) = eval::parse_seeds(&self.seeds) {
            p.push(format!("--seeds: {e}"));
        }
        p.extend(env_ok(&self.env));
        if let Some(c) = &self.connect {
            let mut b = BusArgs::loopback(&self.group, "eval", c);
            b.instance = Some(self.sim_instance.clone());
            p.extend(b.problems());
        }
        if !(self.timeout_secs > 0.0 && self.timeout_secs.is_finite()) {
            p.push(format!("--timeout-secs {}: must be > 0", self.timeout_secs));
        }
        if self.max_steps == Some(0) {
            p.push("--max-steps 0: at least one step".into());
        }
        if self.oracle_horizon.is_some_and(|h| h < 2) {
            p.push("--oracle-horizon: at least 2 (the two-stage candidates)".into());
        }
        if self.diagnose_every == 0 {
            p.push("--diagnose-every 0: at least 1 (every replan)".into());
        }
        if !(self.oracle_grass_penalty >= 0.0 && self.oracle_grass_penalty.is_finite()) {
            p.push(format!(
                "--oracle-grass-penalty {}: must be ≥ 0",
                self.oracle_grass_penalty
            ));
        }
        if self.diagnose && self.models.planner != "paper" && methods.contains(&Method::Mpc) {
            p.push("--diagnose: the fidelity figures need --planner paper".into());
        }
        p
    }

    /// The true rule of the diagnostics.
    fn rule(&self) -> diagnose::TrueRule {
        diagnose::TrueRule {
            grass_penalty: self.oracle_grass_penalty,
        }
    }

    /// Methods stepped beside the in-process simulator.
    fn shadowed(&self, m: Method) -> bool {
        m == Method::Oracle || (self.diagnose && m == Method::Mpc)
    }
}

impl RunArgs {
    fn problems(&self) -> Vec<String> {
        let mut p = self.bus.problems();
        match self.method.as_str() {
            "mpc" => p.extend(self.models.problems(true)),
            "constant" | "random" => {}
            m => p.push(format!("--method {m}: one of mpc, constant, random")),
        }
        p.extend(env_ok(&self.env));
        if !(self.rate > 0.0 && self.rate <= 1000.0) {
            p.push(format!("--rate {}: must be in (0, 1000] Hz", self.rate));
        }
        if self
            .duration_secs
            .is_some_and(|d| !(d > 0.0 && d.is_finite()))
        {
            p.push("--duration-secs must be > 0".into());
        }
        if !(self.dream_hz >= 0.0 && self.dream_hz.is_finite()) {
            p.push(format!("--dream-hz {}: must be ≥ 0", self.dream_hz));
        }
        if let Err(e) = dropj_protocol::keys::check_name("instance", &self.sim_instance) {
            p.push(format!("--sim-instance: {e}"));
        }
        p
    }
}

impl Cli {
    /// What `--check-args` (`dropj validate`) reports, without loading a model or opening the bus.
    fn problems(&self) -> Vec<String> {
        match &self.cmd {
            Cmd::Eval(a) => a.problems(),
            Cmd::Run(a) => a.problems(),
        }
    }
}

fn main() -> ExitCode {
    let (args, check) = dropj_bus::app::check_args_mode();
    let cli = Cli::parse_from(args);
    if check {
        return dropj_bus::app::check_report(NAME, &cli.problems());
    }
    dropj_bus::app::main_async(NAME, run(cli))
}

async fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.cmd {
        Cmd::Eval(a) => eval_cmd(a).await,
        Cmd::Run(a) => run_cmd(a).await,
    }
}

/// A policy by name (`mpc` loads the models and checks that they belong together).
fn make_policy(
    method: Method,
    m: &Models,
    env: &str,
    decoder: bool,
) -> anyhow::Result<Box<dyn Policy + Send>> {
    Ok(match method {
        Method::Constant => Box::new(Constant),
        Method::Random => Box::new(UniformRandom::new(m.policy_seed)),
        Method::Mpc => {
            let (Some(wm), Some(rw)) = (&m.wm, &m.reward) else {
                anyhow::bail!("the mpc method needs --wm and --reward");
            };
            let opts = m.planner().map_err(anyhow::Error::msg)?;
            let mpc = dropj_mpc_controller::policy::Mpc::load(wm, rw, env, &opts)?;
            Box::new(if decoder { mpc.with_decoder(wm)? } else { mpc })
        }
        Method::Driver => anyhow::bail!("the scripted driver runs inside the simulator"),
        Method::Oracle => anyhow::bail!("the oracle needs the in-process simulator"),
        Method::PixelRule => anyhow::bail!("the pixel rule is built by the eval command"),
    })
}

fn metadata(a: &EvalArgs, method: Method, seeds: &[u64]) -> BTreeMap<String, String> {
    let mut meta = BTreeMap::new();
    meta.insert("source".into(), "dropj-mpc eval".into());
    meta.insert("method".into(), method.name().into());
    meta.insert("env".into(), a.env.clone());
    meta.insert(
        "seeds".into(),
        seeds
            .iter()
            .map(u64::to_string)
            .collect::<Vec<_>>()
            .join(","),
    );
    if let Some(w) = &a.models.wm {
        meta.insert("world_model".into(), w.display().to_string());
    }
    if let Some(r) = &a.models.reward {
        meta.insert("reward_model".into(), r.display().to_string());
    }
    meta.insert("policy_seed".into(), a.models.policy_seed.to_string());
    meta.insert("planner".into(), a.models.planner.clone());
    meta.insert("replan_every".into(), a.models.replan_every.to_string());
    if a.models.pessimism != 0.0 {
        meta.insert("pessimism".into(), a.models.pessimism.to_string());
    }
    if a.models.reset_every != dropj_mpc_controller::candidates::RESET_EVERY {
        meta.insert("reset_every".into(), a.models.reset_every.to_string());
    }
    if a.models.warm_start != 0 {
        meta.insert("warm_start".into(), a.models.warm_start.to_string());
    }
    if a.models.tie_tolerance != 0.0 {
        meta.insert("tie_tolerance".into(), a.models.tie_tolerance.to_string());
    }
    if a.models.tie_agreement {
        meta.insert("tie_agreement".into(), "true".into());
    }
    if a.models.brake_margin != 0.0 {
        meta.insert("brake_margin".into(), a.models.brake_margin.to_string());
    }
    if let Some(h) = a.models.horizon {
        meta.insert("horizon".into(), h.to_string());
    }
    meta
}

/// The scripted driver on the same tracks: `dropj-simulator collect` (it needs the simulator's
/// own state, which the bus does not carry) into `recordings/driver-*.mcap`, with deliberate
/// grass excursions off; the figures are its episode END events.
fn driver_episodes(
    a: &EvalArgs,
    seeds: &[u64],
    rec_dir: &Path,
) -> anyhow::Result<Vec<EpisodeResult>> {
    let exe = std::env::current_exe().context("finding this executable")?;
    let bin = exe
        .parent()
        .context("this executable has no folder")?
        .join("dropj-simulator");
    anyhow::ensure!(
        bin.is_file(),
        "{} not found: build it (`cargo build --bins`)",
        bin.display()
    );
    // Consecutive seeds go into one call (episode k uses seed + k).
    let mut runs: Vec<(u64, u32)> = Vec::new();
    for &s in seeds {
        match runs.last_mut() {
            Some((start, n)) if *start + u64::from(*n) == s => *n += 1,
            _ => runs.push((s, 1)),
        }
    }
    let tmp = rec_dir.join("driver.tmp");
    let mut out = Vec::new();
    for (start, n) in runs {
        let _ = std::fs::remove_dir_all(&tmp);
        let o = Command::new(&bin)
            .args(["collect", "--env", &a.env, "--episodes", &n.to_string()])
            .args(["--seed", &start.to_string(), "--excursions-per-min", "0"])
            .arg("--out")
            .arg(&tmp)
            .output()
            .with_context(|| format!("running {} collect", bin.display()))?;
        anyhow::ensure!(
            o.status.success(),
            "{} collect failed: {}",
            bin.display(),
            String::from_utf8_lossy(&o.stderr).trim()
        );
        let file = tmp.join(format!("{}-s{start}-n{n}.mcap", a.env));
        let dest = rec_dir.join(format!("driver-s{start}-n{n}.mcap"));
        std::fs::rename(&file, &dest)
            .with_context(|| format!("moving {} to {}", file.display(), dest.display()))?;
        let mut eps = eval::driver_results(&dest)?;
        if let Some(cut) = a.max_steps {
            // The driver cannot be cut short; say so rather than compare unequal episodes.
            tracing::warn!(
                cut,
                "--max-steps does not apply to the scripted driver (full episodes)"
            );
        }
        out.append(&mut eps);
    }
    let _ = std::fs::remove_dir_all(&tmp);
    Ok(out)
}

async fn eval_cmd(a: EvalArgs) -> anyhow::Result<()> {
    let problems = a.problems();
    anyhow::ensure!(problems.is_empty(), "{}", problems.join("; "));
    let methods = a.methods()?;
    let seeds = eval::parse_seeds(&a.seeds)?;
    let rec_dir = a.out.join("recordings");
    std::fs::create_dir_all(&rec_dir).with_context(|| format!("creating {}", rec_dir.display()))?;
    // Load the models first: a refused checkpoint fails before anything starts.
    let shadow = methods
        .iter()
        .any(|&m| a.shadowed(m))
        .then(|| diagnose::sim_config(&a.env).map(diagnose::Shadow::shared))
        .transpose()?;
    let sink: diagnose::DiagnosisSink = Default::default();
    let mut spec: Option<PlanSpec> = None;
    let mut loaded: Vec<(Method, Option<Box<dyn Policy + Send>>)> = Vec::new();
    for &m in methods.iter().filter(|m| **m != Method::Driver) {
        let p: Option<Box<dyn Policy + Send>> = match (m, &shadow) {
            (Method::Oracle, _) => None,
            (Method::PixelRule, _) => {
                let Some(wm) = &a.models.wm else {
                    anyhow::bail!("the pixel-rule method needs --wm");
                };
                let opts = a.models.planner().map_err(anyhow::Error::msg)?;
                Some(Box::new(dropj_mpc_controller::policy::Mpc::pixel_rule(
                    wm, &a.env, &opts, a.sight,
                )?))
            }
            (Method::Mpc, Some(sh)) if a.diagnose => {
                let (Some(wm), Some(rw)) = (&a.models.wm, &a.models.reward) else {
                    anyhow::bail!("the mpc method needs --wm and --reward");
                };
                let opts = a.models.planner().map_err(anyhow::Error::msg)?;
                let mpc = dropj_mpc_controller::policy::Mpc::load(wm, rw, &a.env, &opts)?;
                spec = Some(diagnose::plan_spec(&mpc));
                Some(Box::new(DiagnosedMpc::new(
                    mpc,
                    rw,
                    sh.clone(),
                    a.diagnose_every,
                    a.rule(),
                    sink.clone(),
                )?))
            }
            _ => Some(make_policy(m, &a.models, &a.env, false)?),
        };
        loaded.push((m, p));
    }
    let spec = match spec {
        Some(s) => s,
        None => PlanSpec {
            env: dropj_mpc_controller::policy::planner_env(&a.env)?,
            horizon: a
                .models
                .horizon
                .unwrap_or(dropj_mpc_controller::candidates::H_PREFERENCE),
            replan_every: a.models.replan_every,
            seed: a.models.policy_seed,
        },
    };
    let oracle_spec = PlanSpec {
        horizon: a.oracle_horizon.unwrap_or(spec.horizon),
        ..spec
    };
    let mut policies: Vec<(Method, Box<dyn Policy + Send>)> = Vec::new();
    for (m, p) in loaded {
        let p = match (p, &shadow) {
            (Some(p), _) => p,
            (None, Some(sh)) => Box::new(
                Oracle::new(sh.clone(), oracle_spec, a.rule()).map_err(anyhow::Error::msg)?,
            ) as Box<dyn Policy + Send>,
            (None, None) => anyhow::bail!("the oracle needs the in-process simulator"),
        };
        policies.push((m, p));
    }
    let (sim, endpoint, group) = match &a.connect {
        Some(c) => (None, c.clone(), a.group.clone()),
        None => {
            let s = serve::start_simulator(&a.env, "eval", "sim0")?;
            let e = s.endpoint.clone();
            (Some(s), e, "eval".to_string())
        }
    };
    let bus = serve::open_eval_bus(&group, &endpoint).await?;
    let rt = tokio::runtime::Handle::current();
    let instance = if a.connect.is_some() {
        a.sim_instance.clone()
    } else {
        "sim0".into()
    };
    let a = Arc::new(a);
    let a2 = a.clone();
    let seeds2 = seeds.clone();
    let bus2 = bus.clone();
    let shadow2 = shadow.clone();
    let t_all = Instant::now();
    let work = tokio::task::spawn_blocking(move || -> anyhow::Result<Vec<EpisodeResult>> {
        let a = a2;
        let timeout = Duration::from_secs_f64(a.timeout_secs);
        let mut env = serve::BusSim::new(bus2, rt, &instance, 0, timeout);
        let ready = if a.connect.is_some() {
            2 * timeout
        } else {
            (2 * timeout).max(Duration::from_secs(20))
        };
        env.wait_ready(ready)?;
        let mut all = Vec::new();
        for (m, mut policy) in policies {
            let path = rec_dir.join(format!("{}.mcap", m.name()));
            let mut rec = EpisodeRecorder::create(&path, m.name(), metadata(&a, m, &seeds2))?;
            let t0 = Instant::now();
            let mut steps = 0u64;
            for &seed in &seeds2 {
                let mut shadowed;
                let env_ref: &mut dyn EnvClient = match &shadow2 {
                    Some(sh) if a.shadowed(m) => {
                        shadowed = ShadowedEnv::new(&mut env, sh.clone());
                        &mut shadowed
                    }
                    _ => &mut env,
                };
                let r = match eval::run_episode(
                    env_ref,
                    policy.as_mut(),
                    seed,
                    a.max_steps,
                    Some(&mut rec),
                ) {
                    Ok(r) => r,
                    Err(e) => {
                        // Keep what was recorded readable, then stop.
                        let _ = rec.finish();
                        return Err(
                            anyhow::Error::new(e).context(format!("{} on track {seed}", m.name()))
                        );
                    }
                };
                steps += u64::from(r.steps);
                println!(
                    "{:>8} track {seed:>3}: return {:>7.1}  grass {:>5.1} %  tiles {:>3}  steps {:>4}  safe {:>3}  ({:.1} s)",
                    m.name(),
                    r.episode_return,
                    100.0 * r.grass_rate,
                    r.tiles,
                    r.steps,
                    r.safe_actions,
                    r.wall_secs
                );
                all.push(r);
            }
            rec.finish()?;
            let secs = t0.elapsed().as_secs_f64();
            println!(
                "{:>8}: {steps} steps in {secs:.1} s ({:.0} steps/s), recorded to {}",
                m.name(),
                steps as f64 / secs.max(1e-9),
                path.display()
            );
            let mine: Vec<&EpisodeResult> = all.iter().filter(|r| r.method == m.name()).collect();
            let extras: Vec<String> = mine
                .first()
                .map(|r| {
                    r.extras
                        .iter()
                        .map(|(k, _)| {
                            let v = eval::mean(mine.iter().filter_map(|r| {
                                r.extras.iter().find(|(j, _)| j == k).map(|(_, v)| *v)
                            }));
                            format!("{k} {v:.2}")
                        })
                        .collect()
                })
                .unwrap_or_default();
            if !extras.is_empty() {
                println!("{:>8}: per episode (mean): {}", m.name(), extras.join(", "));
            }
        }
        if methods.contains(&Method::Driver) {
            let t0 = Instant::now();
            let mut d = driver_episodes(&a, &seeds2, &rec_dir)?;
            for r in &d {
                println!(
                    "{:>8} track {:>3}: return {:>7.1}  grass {:>5.1} %  tiles {:>3}  steps {:>4}",
                    r.method,
                    r.seed,
                    r.episode_return,
                    100.0 * r.grass_rate,
                    r.tiles,
                    r.steps
                );
            }
            println!(
                "  driver: {} episodes in {:.1} s (dropj-simulator collect, recorded to {})",
                d.len(),
                t0.elapsed().as_secs_f64(),
                rec_dir.display()
            );
            all.append(&mut d);
        }
        Ok(all)
    });
    // Ctrl-C or TERM: end the simulator this run started before leaving.
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .context("installing the TERM handler")?;
    let mut results = tokio::select! {
        r = work => r??,
        _ = tokio::signal::ctrl_c() => {
            drop(sim);
            anyhow::bail!("interrupted; the recordings written so far stay in {}", a.out.display());
        }
        _ = term.recv() => {
            drop(sim);
            anyhow::bail!("terminated; the recordings written so far stay in {}", a.out.display());
        }
    };
    drop(sim);
    if let Ok(b) = Arc::try_unwrap(bus) {
        let _ = b.close().await;
    }
    results.sort_by_key(|x| x.seed);
    let report = eval::report(&results, &eval::method_order(&results))?.with_title(format!(
        "dropj eval: {} on {} tracks ({})",
        a.env,
        seeds.len(),
        a.seeds
    ));
    let files = report
        .write(&a.out)
        .context("writing the table and plots")?;
    let versus = eval::versus_constant(&results);
    if !versus.is_empty() {
        let path = a.out.join("versus-constant.md");
        std::fs::write(&path, &versus).with_context(|| format!("writing {}", path.display()))?;
    }
    println!();
    println!("{}", report.markdown());
    if !versus.is_empty() {
        println!("{versus}");
    }
    let diag_files = match &shadow {
        Some(sh) if a.diagnose => {
            let (compared, mismatches) = {
                let s = sh.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
                (s.compared, s.mismatches)
            };
            let diags = sink
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .clone();
            let settings = diagnose::ReportSettings {
                title: format!(
                    "dropj eval --diagnose: {} on {} tracks ({})",
                    a.env,
                    seeds.len(),
                    a.seeds
                ),
                spec,
                oracle_horizon: oracle_spec.horizon,
                candidates: dropj_mpc_controller::candidates::CANDIDATES,
                every: a.diagnose_every,
                rule: a.rule(),
                compared,
                mismatches,
            };
            let (md, files) = diagnose::write_report(&a.out, &results, &diags, &settings)
                .context("writing the diagnostics")?;
            println!("{md}");
            Some(files)
        }
        _ => None,
    };
    if let Some(f) = diag_files {
        println!(
            "diagnostics: {} (CSV: {}, {})",
            f.markdown.display(),
            f.csv.display(),
            f.replans_csv.display()
        );
    }
    println!(
        "evaluated {} methods on {} tracks in {:.1} s",
        eval::method_order(&results).len(),
        seeds.len(),
        t_all.elapsed().as_secs_f64()
    );
    println!(
        "table: {} (CSV: {}, {}, {}); box plots: {}; recordings: {}",
        files.markdown.display(),
        files.episodes_csv.display(),
        files.summary_csv.display(),
        files.tests_csv.display(),
        files
            .plots
            .iter()
            .map(|f| f.display().to_string())
            .collect::<Vec<_>>()
            .join(", "),
        a.out.join("recordings").display()
    );
    Ok(())
}

/// A policy whose every plan takes `.1` longer (`--inject-plan-delay-ms`, for the deadline test).
struct Delayed(Box<dyn Policy + Send>, Duration);

impl Policy for Delayed {
    fn name(&self) -> String {
        self.0.name()
    }
    fn reset(&mut self, seed: u64) {
        self.0.reset(seed);
    }
    fn act(
        &mut self,
        obs: &dropj_mpc_controller::policy::Observation<'_>,
    ) -> Result<dropj_protocol::msg::CarAction, dropj_mpc_controller::policy::PolicyError> {
        std::thread::sleep(self.1);
        self.0.act(obs)
    }
}

async fn run_cmd(a: RunArgs) -> anyhow::Result<()> {
    let problems = a.problems();
    anyhow::ensure!(problems.is_empty(), "{}", problems.join("; "));
    let method = Method::parse(&a.method)?;
    let mut policy = make_policy(method, &a.models, &a.env, a.dream_hz > 0.0)?;
    if a.inject_plan_delay_ms > 0 {
        policy = Box::new(Delayed(
            policy,
            Duration::from_millis(a.inject_plan_delay_ms),
        ));
    }
    let bus = Arc::new(dropj_bus::Bus::open("mpc", &a.bus).await?);
    let opts = serve::DeployOptions {
        sim_instance: a.sim_instance.clone(),
        period: Duration::from_secs_f64(1.0 / a.rate),
        duration: a.duration_secs.map(Duration::from_secs_f64),
        dream_every: if a.dream_hz > 0.0 {
            Duration::from_secs_f64(1.0 / a.dream_hz)
        } else {
            Duration::MAX
        },
    };
    let c = serve::deploy(bus, policy, opts).await?;
    println!(
        "deployment: acted on {} observations; safe actions: {} stale (no fresh observation within two periods), {} past the deadline, {} refused observations; {} restarts of the controller",
        c.acted, c.stale_safe, c.deadline_safe, c.policy_safe, c.resets
    );
    Ok(())
}
