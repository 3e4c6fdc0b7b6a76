//! `dropj eval`'s flags and their checks (every problem named at once, for `--check-args`).

use clap::Args;
use dropj_mpc_controller::args::{ModelArgs, env_ok};
use std::path::PathBuf;

use crate::method::Method;

/// Evaluate methods on seeded tracks: each method drives the same tracks of a lockstep
/// simulator (started here unless --connect), every run is recorded to MCAP, and one
/// comparison table (markdown + CSV, with the paper's significance tests) and box plots are
/// written to --out. The baselines constant [0, 0.2, 0], uniform random and the simulator's
/// scripted driver are always in the table.
#[derive(Args, Debug)]
pub struct EvalArgs {
    #[command(flatten)]
    pub models: ModelArgs,
    /// Environment: cr, ocr-chuck or ocr-cars.
    #[arg(long, default_value = "cr")]
    pub env: String,
    /// Track seeds: `0..9` (both ends included: ten tracks), `0..=9`, or a list `0,3,7`.
    #[arg(long, default_value = "0..9")]
    pub seeds: String,
    /// Methods to evaluate (comma-separated): mpc, constant, random, driver, oracle (with
    /// --diagnose), pixel-rule. Default: mpc when --wm and --reward are given. The baselines
    /// are added in any case. pixel-rule (beyond the paper, needs --wm only) is the same
    /// planner through the world model, each dream step scored −1 when its decoded frame
    /// shows a hazard to the synthetic labeller's eyes (the --sight-* flags) and 0 otherwise:
    /// how a reward that had learnt exactly the rule of labels calling two safe clips equal
    /// would drive.
    #[arg(long, value_delimiter = ',')]
    pub method: Vec<String>,
    /// The learned policy's name in the table, the CSV files and the recordings (e.g. dropj,
    /// drope, drop, dros, or a name of your own): name each reward model apart, so that runs
    /// merged with `dropj-stats report` never pool two reward checkpoints into one method.
    /// Letters, digits, `-` and `_`; not a baseline's name.
    #[arg(long, default_value = "mpc")]
    pub name: String,
    /// How the pixel-rule method reads a decoded frame (the labeller's flags and defaults;
    /// --sight-frames and --sight-max-shift do not apply: rows are read one at a time).
    #[command(flatten, next_help_heading = "Pixel rule (--method pixel-rule)")]
    pub sight: dropj_vision::sight::Sight,
    /// Output folder: table.md, episodes.csv, summary.csv, box-*.png, recordings/*.mcap.
    #[arg(long, default_value = "runs/eval")]
    pub out: PathBuf,
    /// Endpoint of a running lockstep simulator (e.g. tcp/127.0.0.1:7447); without it a
    /// `dropj-simulator serve` is started on a free loopback port and ended afterwards.
    #[arg(long)]
    pub connect: Option<String>,
    /// The group of the simulator (with --connect).
    #[arg(long, default_value = "eval")]
    pub group: String,
    /// The simulator's instance name (with --connect).
    #[arg(long, default_value = "sim0")]
    pub sim_instance: String,
    /// Seconds a lockstep request may take before the simulator counts as gone (waiting for a
    /// simulator to come up takes up to twice this, at least 20 s for one started here).
    #[arg(long, default_value_t = 10.0)]
    pub timeout_secs: f64,
    /// Cut every episode after this many steps (quick checks; the paper runs until the
    /// simulator ends the episode, 1000 steps or out of the playfield).
    #[arg(long)]
    pub max_steps: Option<u32>,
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
    pub diagnose: bool,
    /// With --diagnose: diagnose every k-th replan of mpc (1 = every replan; each costs S·H
    /// rendered simulator steps and as many VAE encodes).
    #[arg(long, default_value_t = crate::diagnose::DEFAULT_EVERY)]
    pub diagnose_every: usize,
    /// With --diagnose: an extra penalty per off-road step (the flag the grass rate counts) in
    /// the oracle's and the true scores, on top of the simulator's own −1 (0: the simulator's
    /// reward alone).
    #[arg(long, default_value_t = 0.0)]
    pub oracle_grass_penalty: f64,
    /// With --diagnose: the oracle's planning horizon (default: the mpc's H, so that the oracle
    /// is the same planner; a longer one shows what the horizon alone costs).
    #[arg(long)]
    pub oracle_horizon: Option<usize>,
}

impl EvalArgs {
    /// The methods of this run: the requested ones (mpc when --wm and --reward are given and
    /// none is), the oracle with --diagnose, then the baselines.
    pub fn methods(&self) -> anyhow::Result<Vec<Method>> {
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

    /// What `--check-args` (`dropj validate`) reports, without loading a model or opening the
    /// bus.
    pub fn problems(&self) -> Vec<String> {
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
        if let Err(e) = crate::runner::parse_seeds(&self.seeds) {
            p.push(format!("--seeds: {e}"));
        }
        p.extend(env_ok(&self.env));
        p.extend(self.name_problem());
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
    pub fn rule(&self) -> crate::diagnose::TrueRule {
        crate::diagnose::TrueRule {
            grass_penalty: self.oracle_grass_penalty,
        }
    }

    /// Methods stepped beside the in-process simulator.
    pub fn shadowed(&self, m: Method) -> bool {
        m == Method::Oracle || (self.diagnose && m == Method::Mpc)
    }

    /// The row name of method `m`: `--name` for the learned policy, the method's own name for
    /// the others.
    pub fn row_name(&self, m: Method) -> String {
        match m {
            Method::Mpc => self.name.clone(),
            other => other.name().to_string(),
        }
    }

    fn name_problem(&self) -> Option<String> {
        let n = self.name.as_str();
        let ok_chars = !n.is_empty()
            && n.chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
        if !ok_chars {
            return Some(format!(
                "--name {n:?}: letters, digits, '-' and '_' (it names files and table rows)"
            ));
        }
        Method::ALL
            .iter()
            .find(|m| **m != Method::Mpc && m.name() == n)
            .map(|m| {
                format!(
                    "--name {n}: the {} baseline's name; choose another",
                    m.name()
                )
            })
    }
}
