//! The diagnosis report: `diagnose.md`, `diagnose.csv` and `diagnose-replans.csv`.

use std::path::{Path, PathBuf};

use crate::runner::EpisodeResult;

use super::*;

/// Settings printed with the report.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportSettings {
    /// Title line.
    pub title: String,
    /// H, R, S.
    pub spec: PlanSpec,
    /// The oracle's H (the planner's unless asked otherwise).
    pub oracle_horizon: usize,
    /// Candidates per replan.
    pub candidates: usize,
    /// k.
    pub every: usize,
    /// The rule.
    pub rule: TrueRule,
    /// Steps the shadow compared and how many differed.
    pub compared: u64,
    /// Of them, mismatches.
    pub mismatches: u64,
}

fn f(x: f64, p: usize) -> String {
    if x.is_finite() {
        format!("{x:.p$}")
    } else {
        "–".into()
    }
}

fn csv_f(x: f64) -> String {
    if x.is_finite() {
        format!("{x:.6}")
    } else {
        String::new()
    }
}

/// The files of a report.
#[derive(Debug, Clone)]
pub struct ReportFiles {
    /// diagnose.md
    pub markdown: PathBuf,
    /// diagnose.csv (per episode)
    pub csv: PathBuf,
    /// diagnose-replans.csv (per diagnosed replan)
    pub replans_csv: PathBuf,
}

/// The markdown of the diagnostics: the oracle against the learned MPC (and every other method
/// of `results`), then the per-episode fidelity table with its means.
pub fn markdown(
    results: &[EpisodeResult],
    diags: &[EpisodeDiagnosis],
    s: &ReportSettings,
) -> String {
    let mut md = format!("# {}\n\n", s.title);
    md.push_str(&format!(
        "Planner: S = {}, H = {}, replan every R = {} (candidate seed {}). True rule: the simulator's step reward{}; a candidate that leaves the playfield inside the horizon scores its remaining steps as off-road.\n\n",
        s.candidates,
        s.spec.horizon,
        s.spec.replan_every,
        s.spec.seed,
        if s.rule.grass_penalty == 0.0 {
            String::new()
        } else {
            format!(" − {} per off-road step", s.rule.grass_penalty)
        }
    ));
    md.push_str(&format!(
        "## Oracle MPC (the simulator as the model, H = {}) and the other methods\n\n",
        s.oracle_horizon
    ));
    md.push_str("| method | episodes | mean return | median return | mean grass rate | mean tiles |\n|---|---:|---:|---:|---:|---:|\n");
    for m in crate::table::method_order(results) {
        let mut rets: Vec<f64> = results
            .iter()
            .filter(|r| r.method == m)
            .map(|r| r.episode_return)
            .collect();
        rets.sort_by(f64::total_cmp);
        let mine: Vec<&EpisodeResult> = results.iter().filter(|r| r.method == m).collect();
        let median = dropj_stats::quantile(&rets, 0.5).unwrap_or(f64::NAN);
        md.push_str(&format!(
            "| {m} | {} | {} | {} | {} % | {} |\n",
            mine.len(),
            f(crate::table::mean(rets.iter().copied()), 1),
            f(median, 1),
            f(
                100.0 * crate::table::mean(mine.iter().map(|r| r.grass_rate)),
                2
            ),
            f(
                crate::table::mean(mine.iter().map(|r| f64::from(r.tiles))),
                1
            ),
        ));
    }
    md.push('\n');
    if !diags.is_empty() {
        md.push_str(&format!(
            "## Fidelity of the learned MPC's planning ({}, true scores from snapshot rollouts)\n\n",
            match s.every {
                1 => "every replan".to_string(),
                2 => "every 2nd replan".to_string(),
                3 => "every 3rd replan".to_string(),
                k => format!("every {k}th replan"),
            }
        ));
        md.push_str("ρ: Spearman rank correlation over the candidates of one replan, averaged over the replans where it is defined. *plan* = ρ(dream score, true score); *reward* = ρ(Σ r̂ of the real rollout's states, true score); *model* = ρ(dream score, Σ r̂ of the real states): the world model's share alone. *undefined*: replans without a ρ plan (all true or all dream scores equal). *decisive*: replans whose true scores differ; over them, *best* / *top 3*: the dream's pick is the true best / within the true top 3 (no candidate, or fewer than 3, truly better), and *regret*: true score of the true best − of the pick. *pace*: how far each candidate's open-loop dream keeps up with its true future (the true step whose μ lies nearest the dream's last latent, over the steps dreamt; 1 keeps pace, less lags), mean over the candidates and replans.\n\n");
        md.push_str("| seed | replans | diagnosed | ρ plan | undefined | decisive | best | top 3 | regret | ρ reward | ρ model | pace |\n|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
        let sums: Vec<EpisodeSummary> = diags.iter().map(EpisodeDiagnosis::summary).collect();
        for (d, x) in diags.iter().zip(&sums) {
            md.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} | {} % | {} % | {} | {} | {} | {} |\n",
                d.seed,
                d.replans,
                x.diagnosed,
                f(x.rho_plan, 3),
                x.undefined,
                x.decisive,
                f(100.0 * x.true_best, 1),
                f(100.0 * x.true_top3, 1),
                f(x.regret, 2),
                f(x.rho_reward, 3),
                f(x.rho_model, 3),
                f(x.pace, 3)
            ));
        }
        let m = |g: fn(&EpisodeSummary) -> f64| {
            let v: Vec<f64> = sums.iter().map(g).filter(|v| v.is_finite()).collect();
            if v.is_empty() {
                f64::NAN
            } else {
                v.iter().sum::<f64>() / v.len() as f64
            }
        };
        md.push_str(&format!(
            "| **mean** (counts: total) | {} | {} | {} | {} | {} | {} % | {} % | {} | {} | {} | {} |\n\n",
            diags.iter().map(|d| d.replans).sum::<u64>(),
            sums.iter().map(|x| x.diagnosed).sum::<usize>(),
            f(m(|x| x.rho_plan), 3),
            sums.iter().map(|x| x.undefined).sum::<usize>(),
            sums.iter().map(|x| x.decisive).sum::<usize>(),
            f(100.0 * m(|x| x.true_best), 1),
            f(100.0 * m(|x| x.true_top3), 1),
            f(m(|x| x.regret), 2),
            f(m(|x| x.rho_reward), 3),
            f(m(|x| x.rho_model), 3),
            f(m(|x| x.pace), 3)
        ));
        md.push_str(&format!(
            "Diagnostics took {:.1} s; {} replans skipped.\n\n",
            diags.iter().map(|d| d.secs).sum::<f64>(),
            diags.iter().map(|d| d.skipped).sum::<u64>()
        ));
    }
    md.push_str(&format!(
        "The in-process simulator matched the bus simulator on {} of {} compared steps.\n",
        s.compared - s.mismatches,
        s.compared
    ));
    md
}

/// Writes `diagnose.md`, `diagnose.csv` (one row per MPC episode) and `diagnose-replans.csv`
/// (one row per diagnosed replan) into `dir`; returns the markdown and the paths.
pub fn write_report(
    dir: &Path,
    results: &[EpisodeResult],
    diags: &[EpisodeDiagnosis],
    s: &ReportSettings,
) -> std::io::Result<(String, ReportFiles)> {
    std::fs::create_dir_all(dir)?;
    let md = markdown(results, diags, s);
    let files = ReportFiles {
        markdown: dir.join("diagnose.md"),
        csv: dir.join("diagnose.csv"),
        replans_csv: dir.join("diagnose-replans.csv"),
    };
    std::fs::write(&files.markdown, &md)?;
    let mut csv = String::from(
        "seed,replans,diagnosed,rho_plan,undefined,decisive,true_best,true_top3,regret,rho_reward,rho_model,skipped,secs,pace\n",
    );
    for d in diags {
        let x = d.summary();
        csv.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{:.3},{}\n",
            d.seed,
            d.replans,
            x.diagnosed,
            csv_f(x.rho_plan),
            x.undefined,
            x.decisive,
            csv_f(x.true_best),
            csv_f(x.true_top3),
            csv_f(x.regret),
            csv_f(x.rho_reward),
            csv_f(x.rho_model),
            d.skipped,
            d.secs,
            csv_f(x.pace)
        ));
    }
    std::fs::write(&files.csv, csv)?;
    let mut rc = String::from(
        "seed,step,best,rho_plan,rho_reward,rho_model,decisive,true_best,true_top3,regret,dream,truth,rhat,pace,paces\n",
    );
    let join = |v: &[f64]| {
        v.iter()
            .map(|x| format!("{x:.4}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    for d in diags {
        for r in &d.records {
            let o = |x: Option<f64>| x.map(csv_f).unwrap_or_default();
            rc.push_str(&format!(
                "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
                d.seed,
                r.step,
                r.best,
                o(r.rho_plan),
                o(r.rho_reward),
                o(r.rho_model),
                u8::from(r.decisive),
                u8::from(r.true_best),
                u8::from(r.true_top3),
                r.regret,
                join(&r.dream),
                join(&r.truth),
                join(&r.rhat),
                o(r.pace),
                join(&r.paces)
            ));
        }
    }
    std::fs::write(&files.replans_csv, rc)?;
    Ok((md, files))
}
