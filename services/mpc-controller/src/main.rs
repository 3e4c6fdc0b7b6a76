//! `dropj-mpc` (launched as `dropj mpc …`): `run` deploys a policy in real time at the
//! simulator's 50 Hz with the watchdog. Arguments and printing only; the bus lives in
//! `serve.rs`, the bookkeeping in the library. Evaluation is `dropj-eval` (`dropj eval …`).

mod serve;

use clap::{Args, Parser, Subcommand};
use dropj_bus::BusArgs;
use dropj_mpc_controller::args::{ModelArgs, env_ok, make_policy};
use dropj_mpc_controller::policy::Policy;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;

const NAME: &str = "dropj-mpc";

/// Model-predictive control through the world model and the learned reward, deployed in real
/// time over the bus (`run`). Evaluation against a lockstep simulator is `dropj eval`.
#[derive(Parser, Debug)]
#[command(name = "dropj-mpc", version)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Deploy in real time: subscribe to the simulator's `obs`, publish `action` for each
    /// observation; a watchdog publishes the safe action (no gas, brake) when no fresh
    /// observation arrived within two control periods or a plan missed its deadline.
    Run(RunArgs),
}

#[derive(Args, Debug)]
struct RunArgs {
    #[command(flatten)]
    models: ModelArgs,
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
        Cmd::Run(a) => run_cmd(a).await,
    }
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
    let mut policy = make_policy(&a.method, &a.models, &a.env, a.dream_hz > 0.0)?;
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
