//! `dropj-eval` (launched as `dropj eval …`): drives seeded episodes of the learned policy and
//! the baselines against a lockstep simulator, records them to MCAP and writes the comparison
//! table and box plots. Arguments and the bus only; the run's steps are the library's
//! (`dropj_eval::run`), the lockstep client is `bus.rs`.

mod bus;

use anyhow::Context;
use clap::Parser;
use dropj_bus::BusArgs;
use dropj_eval::args::EvalArgs;
use dropj_eval::method::Method;
use dropj_eval::run;
use dropj_eval::runner::EpisodeResult;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::{Duration, Instant};

const NAME: &str = "dropj-eval";

/// Evaluate methods on seeded tracks: each method drives the same tracks of a lockstep
/// simulator (started here unless --connect), every run is recorded to MCAP, and one
/// comparison table (markdown + CSV, with the paper's significance tests) and box plots are
/// written to --out. The baselines constant [0, 0.2, 0], uniform random and the simulator's
/// scripted driver are always in the table.
#[derive(Parser, Debug)]
#[command(name = "dropj-eval", version)]
struct Cli {
    #[command(flatten)]
    eval: EvalArgs,
}

impl Cli {
    /// What `--check-args` (`dropj validate`) reports, without loading a model or opening the bus.
    fn problems(&self) -> Vec<String> {
        let a = &self.eval;
        let mut p = a.problems();
        if let Some(c) = &a.connect {
            let mut b = BusArgs::loopback(&a.group, "eval", c);
            b.instance = Some(a.sim_instance.clone());
            p.extend(b.problems());
        }
        p
    }
}

fn main() -> ExitCode {
    let (args, check) = dropj_bus::app::check_args_mode();
    let cli = Cli::parse_from(args);
    if check {
        return dropj_bus::app::check_report(NAME, &cli.problems());
    }
    dropj_bus::app::main_async(NAME, eval(cli))
}

async fn eval(cli: Cli) -> anyhow::Result<()> {
    let problems = cli.problems();
    anyhow::ensure!(problems.is_empty(), "{}", problems.join("; "));
    let a = Arc::new(cli.eval);
    let seeds = dropj_eval::runner::parse_seeds(&a.seeds)?;
    let rec_dir = a.out.join("recordings");
    std::fs::create_dir_all(&rec_dir).with_context(|| format!("creating {}", rec_dir.display()))?;
    // Load the models first: a refused checkpoint fails before anything starts.
    let mut prepared = run::prepare(&a)?;
    let policies = std::mem::take(&mut prepared.policies);
    let (sim, endpoint, group, instance) = match &a.connect {
        Some(c) => (None, c.clone(), a.group.clone(), a.sim_instance.clone()),
        None => {
            let s = bus::start_simulator(&a.env, "eval", "sim0")?;
            let e = s.endpoint.clone();
            (Some(s), e, "eval".to_string(), "sim0".to_string())
        }
    };
    let bus = bus::open_eval_bus(&group, &endpoint).await?;
    let rt = tokio::runtime::Handle::current();
    let t_all = Instant::now();
    let (a2, bus2, seeds2, shadow) = (
        a.clone(),
        bus.clone(),
        seeds.clone(),
        prepared.shadow.clone(),
    );
    let with_driver = prepared.methods.contains(&Method::Driver);
    let work = tokio::task::spawn_blocking(move || -> anyhow::Result<Vec<EpisodeResult>> {
        let timeout = Duration::from_secs_f64(a2.timeout_secs);
        let mut env = bus::BusSim::new(bus2, rt, &instance, 0, timeout);
        let ready = if a2.connect.is_some() {
            2 * timeout
        } else {
            (2 * timeout).max(Duration::from_secs(20))
        };
        env.wait_ready(ready)?;
        let mut all = run::drive(&a2, &mut env, policies, &shadow, &seeds2, &rec_dir)?;
        if with_driver {
            let simulator = bus::sibling("dropj-simulator", "build it (`cargo build --bins`)")?;
            all.append(&mut run::driver_episodes(
                &a2, &simulator, &seeds2, &rec_dir,
            )?);
        }
        Ok(all)
    });
    let mut results = until_signal(work, &a, sim).await?;
    if let Ok(b) = Arc::try_unwrap(bus) {
        let _ = b.close().await;
    }
    run::write_outputs(&a, &prepared, &seeds, &mut results, t_all)
}

/// The episodes, or an error when Ctrl-C or TERM came first; either way the simulator this run
/// started is ended before returning.
async fn until_signal(
    work: tokio::task::JoinHandle<anyhow::Result<Vec<EpisodeResult>>>,
    a: &EvalArgs,
    sim: Option<bus::SimChild>,
) -> anyhow::Result<Vec<EpisodeResult>> {
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .context("installing the TERM handler")?;
    let out = tokio::select! {
        r = work => r?,
        _ = tokio::signal::ctrl_c() => Err(anyhow::anyhow!(
            "interrupted; the recordings written so far stay in {}", a.out.display()
        )),
        _ = term.recv() => Err(anyhow::anyhow!(
            "terminated; the recordings written so far stay in {}", a.out.display()
        )),
    };
    drop(sim);
    out
}
