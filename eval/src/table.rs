//! The comparison table of an evaluation's episodes: the figures of the reference's §1.3 with
//! the tests of `dropj-stats`, and each method against the constant policy.

use crate::runner::EpisodeResult;

/// The methods of `results` in the order they first appear.
pub fn method_order(results: &[EpisodeResult]) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for r in results {
        if !out.contains(&r.method) {
            out.push(r.method.clone());
        }
    }
    out
}

/// The extra columns every episode of `results` carries (a figure only some methods have is
/// left out of the shared table; it stays in those methods' recordings and logs).
pub fn common_extras(results: &[EpisodeResult]) -> Vec<String> {
    let Some(first) = results.first() else {
        return Vec::new();
    };
    first
        .extras
        .iter()
        .map(|(k, _)| k.clone())
        .filter(|k| results.iter().all(|r| r.extras.iter().any(|(j, _)| j == k)))
        .collect()
}

/// The comparison table of `results` (methods in `order`): the six figures of §1.3, the safe
/// actions a policy needed, and the extra columns every method has, with the tests of
/// `dropj-stats` (Mann–Whitney U for two methods, Kruskal–Wallis + Dunn–Holm for more).
pub fn report(
    results: &[EpisodeResult],
    order: &[String],
) -> Result<dropj_stats::report::Report, dropj_stats::StatsError> {
    use dropj_stats::report::{Metric, Report};
    let mut rep = Report::new(Metric::standard())?;
    rep.add_metric(Metric::new("safe_actions", "safe actions"))?;
    let extras = common_extras(results);
    for k in &extras {
        rep.add_metric(Metric::new(k, k))?;
    }
    for m in order {
        for r in results.iter().filter(|r| &r.method == m) {
            let mut row = vec![
                r.episode_return,
                r.grass_rate,
                r.chuckhole_rate,
                r.car_rate,
                f64::from(r.tiles),
                f64::from(r.steps),
                r.safe_actions as f64,
            ];
            for k in &extras {
                row.push(
                    r.extras
                        .iter()
                        .find(|(j, _)| j == k)
                        .map_or(f64::NAN, |(_, v)| *v),
                );
            }
            rep.push(m, r.seed, &row)?;
        }
    }
    Ok(rep)
}

/// Each evaluated method against the constant baseline, as the issue's bar reads ("beating the
/// constant policy with Mann–Whitney p < 0.05"): per method other than the baselines, the
/// two-sided Mann–Whitney U on return and on grass rate against `constant` (markdown). Empty
/// when there is no such method.
pub fn versus_constant(results: &[EpisodeResult]) -> String {
    let col = |m: &str, f: fn(&EpisodeResult) -> f64| -> Vec<f64> {
        results.iter().filter(|r| r.method == m).map(f).collect()
    };
    let baselines = ["constant", "random", "driver"];
    let mut out = String::new();
    for m in method_order(results)
        .iter()
        .filter(|m| !baselines.contains(&m.as_str()))
    {
        for (label, f) in [
            (
                "return",
                (|r: &EpisodeResult| r.episode_return) as fn(&EpisodeResult) -> f64,
            ),
            ("grass rate", |r: &EpisodeResult| r.grass_rate),
        ] {
            let (a, b) = (col(m, f), col("constant", f));
            let line = match dropj_stats::mann_whitney_u(&a, &b) {
                Ok(t) => format!(
                    "| {m} vs constant | {label} | {:.4} | {:.4} | {:.1} | {:.4} |",
                    mean(a.iter().copied()),
                    mean(b.iter().copied()),
                    t.u1,
                    t.p
                ),
                Err(e) => format!("| {m} vs constant | {label} | – | – | – | {e} |"),
            };
            if out.is_empty() {
                out.push_str("## Against the constant policy (two-sided Mann–Whitney U)\n\n");
                out.push_str("| pair | metric | mean | constant's mean | U | p |\n");
                out.push_str("|---|---|---:|---:|---:|---:|\n");
            }
            out.push_str(&line);
            out.push('\n');
        }
    }
    out
}

/// Mean of a column (0 for none).
pub fn mean(xs: impl IntoIterator<Item = f64>) -> f64 {
    let (s, n) = xs
        .into_iter()
        .fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 { 0.0 } else { s / n as f64 }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(method: &str, seed: u64, ret: f64) -> EpisodeResult {
        EpisodeResult {
            method: method.into(),
            seed,
            episode_return: ret,
            grass_rate: 0.1,
            chuckhole_rate: 0.0,
            car_rate: 0.0,
            tiles: 1,
            steps: 10,
            end_reason: "time_limit".into(),
            safe_actions: 0,
            wall_secs: 0.0,
            extras: vec![("only_mpc".into(), 1.0)],
        }
    }

    #[test]
    fn the_table_and_the_comparison_with_the_constant_policy() {
        let mut rs = Vec::new();
        for s in 0..5 {
            rs.push(result("mpc", s, 100.0 + s as f64));
            rs.push(result("constant", s, -50.0 - s as f64));
        }
        let md = versus_constant(&rs);
        // Five against five, no ties, fully separated: scipy's exact two-sided p = 2/252.
        assert!(md.contains("| mpc vs constant | return |"), "{md}");
        assert!(md.contains("0.0079"), "{md}");
        assert!(versus_constant(&rs[1..2]).is_empty(), "no evaluated method");
        let rep = report(&rs, &method_order(&rs)).expect("report");
        assert!(rep.markdown().contains("safe actions"));
        assert!(common_extras(&rs).contains(&"only_mpc".to_string()));
        rs[1].extras.clear();
        assert!(common_extras(&rs).is_empty());
    }
}
