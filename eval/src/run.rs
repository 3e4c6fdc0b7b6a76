//! One `dropj eval` run in named steps, bus-free: [`prepare`] loads every method's policy (a
//! refused checkpoint fails before anything starts), [`drive`] runs each method on every
//! track of an [`EnvClient`] and records it, [`driver_episodes`] has the simulator's scripted
//! driver run the same tracks, and [`write_outputs`] writes the table, the plots and the
//! diagnosis. The binary opens the bus, starts the simulator and calls these in order.

use anyhow::Context;
use dropj_mpc_controller::args::make_policy;
use dropj_mpc_controller::candidates::{CANDIDATES, H_PREFERENCE, RESET_EVERY};
use dropj_mpc_controller::policy::{Mpc, Policy, planner_env};
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::Instant;

use crate::args::EvalArgs;
use crate::diagnose::{
    self, DiagnosedMpc, DiagnosisSink, Oracle, PlanSpec, ShadowedEnv, SharedShadow,
};
use crate::method::Method;
use crate::runner::{self, EnvClient, EpisodeRecorder, EpisodeResult};
use crate::table;

/// What a run drives: each method with its row name and policy, and the diagnostics' state.
pub struct Prepared {
    /// Every method of the run, the scripted driver included.
    pub methods: Vec<Method>,
    /// The methods that drive through the bus simulator: (method, row name, policy).
    pub policies: Vec<(Method, String, Box<dyn Policy + Send>)>,
    /// The in-process simulator beside the bus one (oracle and `--diagnose`).
    pub shadow: Option<SharedShadow>,
    /// Where the diagnosed MPC leaves its figures.
    pub sink: DiagnosisSink,
    /// The learned planner's setup.
    pub spec: PlanSpec,
    /// The oracle's setup (the planner's, with `--oracle-horizon`).
    pub oracle_spec: PlanSpec,
    /// The reward checkpoint's content hash under each row that uses one.
    pub models: BTreeMap<String, String>,
}

/// The learned policy as `--diagnose` wraps it, or as `make_policy` builds it.
fn learned(
    a: &EvalArgs,
    shadow: &Option<SharedShadow>,
    sink: &DiagnosisSink,
    spec: &mut Option<PlanSpec>,
) -> anyhow::Result<Box<dyn Policy + Send>> {
    match shadow {
        Some(sh) if a.diagnose => {
            let (Some(wm), Some(rw)) = (&a.models.wm, &a.models.reward) else {
                anyhow::bail!("the mpc method needs --wm and --reward");
            };
            let opts = a.models.planner().map_err(anyhow::Error::msg)?;
            let mpc = Mpc::load(wm, rw, &a.env, &opts)?;
            *spec = Some(diagnose::plan_spec(&mpc));
            Ok(Box::new(DiagnosedMpc::new(
                mpc,
                rw,
                sh.clone(),
                a.diagnose_every,
                a.rule(),
                sink.clone(),
            )?))
        }
        _ => Ok(make_policy("mpc", &a.models, &a.env, false)?),
    }
}

/// Loads every method's policy; the oracle is built last, on the learned planner's setup.
pub fn prepare(a: &EvalArgs) -> anyhow::Result<Prepared> {
    let methods = a.methods()?;
    let shadow = methods
        .iter()
        .any(|&m| a.shadowed(m))
        .then(|| diagnose::sim_config(&a.env).map(diagnose::Shadow::shared))
        .transpose()?;
    let sink: DiagnosisSink = Default::default();
    let mut spec: Option<PlanSpec> = None;
    let mut loaded: Vec<(Method, Option<Box<dyn Policy + Send>>)> = Vec::new();
    for &m in methods.iter().filter(|m| **m != Method::Driver) {
        let p: Option<Box<dyn Policy + Send>> = match m {
            Method::Oracle => None,
            Method::PixelRule => {
                let Some(wm) = &a.models.wm else {
                    anyhow::bail!("the pixel-rule method needs --wm");
                };
                let opts = a.models.planner().map_err(anyhow::Error::msg)?;
                Some(Box::new(Mpc::pixel_rule(wm, &a.env, &opts, a.sight)?))
            }
            Method::Mpc => Some(learned(a, &shadow, &sink, &mut spec)?),
            Method::Constant => Some(make_policy("constant", &a.models, &a.env, false)?),
            Method::Random => Some(make_policy("random", &a.models, &a.env, false)?),
            Method::Driver => anyhow::bail!("the scripted driver runs inside the simulator"),
        };
        loaded.push((m, p));
    }
    let spec = match spec {
        Some(s) => s,
        None => PlanSpec {
            env: planner_env(&a.env)?,
            horizon: a.models.horizon.unwrap_or(H_PREFERENCE),
            replan_every: a.models.replan_every,
            seed: a.models.policy_seed,
        },
    };
    let oracle_spec = PlanSpec {
        horizon: a.oracle_horizon.unwrap_or(spec.horizon),
        ..spec
    };
    let mut policies = Vec::new();
    for (m, p) in loaded {
        let p = match (p, &shadow) {
            (Some(p), _) => p,
            (None, Some(sh)) => Box::new(
                Oracle::new(sh.clone(), oracle_spec, a.rule()).map_err(anyhow::Error::msg)?,
            ) as Box<dyn Policy + Send>,
            (None, None) => anyhow::bail!("the oracle needs the in-process simulator"),
        };
        policies.push((m, a.row_name(m), p));
    }
    let mut models = BTreeMap::new();
    if methods.contains(&Method::Mpc)
        && let Some(rw) = &a.models.reward
    {
        let manifest = dropj_model_reward::checkpoint::read_manifest(rw)
            .with_context(|| format!("--reward {}", rw.display()))?;
        models.insert(a.row_name(Method::Mpc), manifest.content_hash);
    }
    Ok(Prepared {
        methods,
        policies,
        shadow,
        sink,
        spec,
        oracle_spec,
        models,
    })
}

/// The metadata record of method `method`'s recording (row name `row`).
pub fn metadata(
    a: &EvalArgs,
    method: Method,
    row: &str,
    seeds: &[u64],
) -> BTreeMap<String, String> {
    let mut meta = BTreeMap::new();
    meta.insert("source".into(), "dropj eval".into());
    meta.insert("method".into(), row.into());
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
    if let Some(r) = &a.models.reward
        && method == Method::Mpc
    {
        meta.insert("reward_model".into(), r.display().to_string());
    }
    let m = &a.models;
    meta.insert("policy_seed".into(), m.policy_seed.to_string());
    meta.insert("planner".into(), m.planner.clone());
    meta.insert("replan_every".into(), m.replan_every.to_string());
    let optional = [
        ("pessimism", m.pessimism != 0.0, m.pessimism.to_string()),
        (
            "reset_every",
            m.reset_every != RESET_EVERY,
            m.reset_every.to_string(),
        ),
        ("warm_start", m.warm_start != 0, m.warm_start.to_string()),
        (
            "tie_tolerance",
            m.tie_tolerance != 0.0,
            m.tie_tolerance.to_string(),
        ),
        ("tie_agreement", m.tie_agreement, "true".to_string()),
        (
            "brake_margin",
            m.brake_margin != 0.0,
            m.brake_margin.to_string(),
        ),
    ];
    for (key, set, value) in optional {
        if set {
            meta.insert(key.into(), value);
        }
    }
    if let Some(h) = m.horizon {
        meta.insert("horizon".into(), h.to_string());
    }
    meta
}

/// One method on every track: recorded to `recordings/<row>.mcap`, a line per episode.
fn drive_method(
    a: &EvalArgs,
    env: &mut dyn EnvClient,
    shadow: &Option<SharedShadow>,
    (m, row, policy): (Method, String, Box<dyn Policy + Send>),
    seeds: &[u64],
    rec_dir: &Path,
) -> anyhow::Result<Vec<EpisodeResult>> {
    let mut policy = policy;
    let path = rec_dir.join(format!("{row}.mcap"));
    let mut rec = EpisodeRecorder::create(&path, &row, metadata(a, m, &row, seeds))?;
    let t0 = Instant::now();
    let mut steps = 0u64;
    let mut mine = Vec::new();
    for &seed in seeds {
        let mut shadowed;
        let env_ref: &mut dyn EnvClient = match shadow {
            Some(sh) if a.shadowed(m) => {
                shadowed = ShadowedEnv::new(env, sh.clone());
                &mut shadowed
            }
            _ => &mut *env,
        };
        let r = match runner::run_episode(
            env_ref,
            policy.as_mut(),
            seed,
            a.max_steps,
            Some(&mut rec),
        ) {
            Ok(mut r) => {
                r.method = row.clone();
                r
            }
            Err(e) => {
                // Keep what was recorded readable, then stop.
                let _ = rec.finish();
                return Err(anyhow::Error::new(e).context(format!("{row} on track {seed}")));
            }
        };
        steps += u64::from(r.steps);
        println!(
            "{:>8} track {seed:>3}: return {:>7.1}  grass {:>5.1} %  tiles {:>3}  steps {:>4}  safe {:>3}  ({:.1} s)",
            row,
            r.episode_return,
            100.0 * r.grass_rate,
            r.tiles,
            r.steps,
            r.safe_actions,
            r.wall_secs
        );
        mine.push(r);
    }
    rec.finish()?;
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "{row:>8}: {steps} steps in {secs:.1} s ({:.0} steps/s), recorded to {}",
        steps as f64 / secs.max(1e-9),
        path.display()
    );
    let extras = mean_extras(&mine);
    if !extras.is_empty() {
        println!("{row:>8}: per episode (mean): {}", extras.join(", "));
    }
    Ok(mine)
}

/// `name mean` of each extra figure of the first episode, over the episodes that have it.
fn mean_extras(mine: &[EpisodeResult]) -> Vec<String> {
    let Some(first) = mine.first() else {
        return Vec::new();
    };
    first
        .extras
        .iter()
        .map(|(k, _)| {
            let v = table::mean(
                mine.iter()
                    .filter_map(|r| r.extras.iter().find(|(j, _)| j == k).map(|(_, v)| *v)),
            );
            format!("{k} {v:.2}")
        })
        .collect()
}

/// Every prepared policy on every track of `env`, one method after the other.
pub fn drive(
    a: &EvalArgs,
    env: &mut dyn EnvClient,
    policies: Vec<(Method, String, Box<dyn Policy + Send>)>,
    shadow: &Option<SharedShadow>,
    seeds: &[u64],
    rec_dir: &Path,
) -> anyhow::Result<Vec<EpisodeResult>> {
    let mut all = Vec::new();
    for p in policies {
        all.append(&mut drive_method(a, env, shadow, p, seeds, rec_dir)?);
    }
    Ok(all)
}

/// Runs of consecutive seeds, `(first, count)`: episode k of one `collect` call uses seed + k.
fn seed_runs(seeds: &[u64]) -> Vec<(u64, u32)> {
    let mut runs: Vec<(u64, u32)> = Vec::new();
    for &s in seeds {
        match runs.last_mut() {
            Some((start, n)) if *start + u64::from(*n) == s => *n += 1,
            _ => runs.push((s, 1)),
        }
    }
    runs
}

/// The scripted driver on the same tracks: `simulator collect` (it needs the simulator's own
/// state, which the bus does not carry) into `recordings/driver-*.mcap`, with deliberate grass
/// excursions off; the figures are its episode END events.
pub fn driver_episodes(
    a: &EvalArgs,
    simulator: &Path,
    seeds: &[u64],
    rec_dir: &Path,
) -> anyhow::Result<Vec<EpisodeResult>> {
    let t0 = Instant::now();
    let tmp = rec_dir.join("driver.tmp");
    let mut out = Vec::new();
    if a.max_steps.is_some() {
        // The driver cannot be cut short; say so rather than compare unequal episodes.
        tracing::warn!("--max-steps does not apply to the scripted driver (full episodes)");
    }
    for (start, n) in seed_runs(seeds) {
        let _ = std::fs::remove_dir_all(&tmp);
        let o = Command::new(simulator)
            .args(["collect", "--env", &a.env, "--episodes", &n.to_string()])
            .args(["--seed", &start.to_string(), "--excursions-per-min", "0"])
            .arg("--out")
            .arg(&tmp)
            .output()
            .with_context(|| format!("running {} collect", simulator.display()))?;
        anyhow::ensure!(
            o.status.success(),
            "{} collect failed: {}",
            simulator.display(),
            String::from_utf8_lossy(&o.stderr).trim()
        );
        let file = tmp.join(format!("{}-s{start}-n{n}.mcap", a.env));
        let dest = rec_dir.join(format!("driver-s{start}-n{n}.mcap"));
        std::fs::rename(&file, &dest)
            .with_context(|| format!("moving {} to {}", file.display(), dest.display()))?;
        out.append(&mut runner::driver_results(&dest)?);
    }
    let _ = std::fs::remove_dir_all(&tmp);
    for r in &out {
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
        out.len(),
        t0.elapsed().as_secs_f64(),
        rec_dir.display()
    );
    Ok(out)
}

/// The diagnosis of `--diagnose` (diagnose.md and its CSV files), printed.
fn write_diagnosis(
    a: &EvalArgs,
    p: &Prepared,
    seeds: &[u64],
    results: &[EpisodeResult],
) -> anyhow::Result<()> {
    let Some(sh) = p.shadow.as_ref().filter(|_| a.diagnose) else {
        return Ok(());
    };
    let (compared, mismatches) = {
        let s = sh.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        (s.compared, s.mismatches)
    };
    let diags = p
        .sink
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
        spec: p.spec,
        oracle_horizon: p.oracle_spec.horizon,
        candidates: CANDIDATES,
        every: a.diagnose_every,
        rule: a.rule(),
        compared,
        mismatches,
    };
    let (md, f) = diagnose::write_report(&a.out, results, &diags, &settings)
        .context("writing the diagnostics")?;
    println!("{md}");
    println!(
        "diagnostics: {} (CSV: {}, {})",
        f.markdown.display(),
        f.csv.display(),
        f.replans_csv.display()
    );
    Ok(())
}

/// The table (markdown, CSV), the box plots, each method against the constant policy and, with
/// `--diagnose`, the diagnosis; each printed with where it was written.
pub fn write_outputs(
    a: &EvalArgs,
    p: &Prepared,
    seeds: &[u64],
    results: &mut [EpisodeResult],
    t_all: Instant,
) -> anyhow::Result<()> {
    results.sort_by_key(|x| x.seed);
    let order = table::method_order(results);
    let mut report = table::report(results, &order)?.with_title(format!(
        "dropj eval: {} on {} tracks ({})",
        a.env,
        seeds.len(),
        a.seeds
    ));
    for (row, hash) in &p.models {
        report.set_model(row, hash)?;
    }
    let files = report
        .write(&a.out)
        .context("writing the table and plots")?;
    let versus = table::versus_constant(results);
    if !versus.is_empty() {
        let path = a.out.join("versus-constant.md");
        std::fs::write(&path, &versus).with_context(|| format!("writing {}", path.display()))?;
    }
    println!();
    println!("{}", report.markdown());
    if !versus.is_empty() {
        println!("{versus}");
    }
    write_diagnosis(a, p, seeds, results)?;
    println!(
        "evaluated {} methods on {} tracks in {:.1} s",
        order.len(),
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn consecutive_seeds_run_in_one_collect_call() {
        assert_eq!(seed_runs(&[0, 1, 2, 5, 6, 9]), vec![(0, 3), (5, 2), (9, 1)]);
        assert_eq!(seed_runs(&[3]), vec![(3, 1)]);
        assert!(seed_runs(&[]).is_empty());
    }
}
