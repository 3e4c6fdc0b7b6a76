//! Tests of three or more groups: Kruskal–Wallis H (`scipy.stats.kruskal`), Dunn's pairwise
//! post-hoc test with the Holm–Bonferroni adjustment (`scikit_posthocs.posthoc_dunn(groups,
//! p_adjust='holm')`) and the Holm step-down adjustment itself (statsmodels' `multipletests(p,
//! method='holm')`).

use statrs::distribution::{ChiSquared, ContinuousCDF};

use crate::error::{StatsError, check_sample};
use crate::mann_whitney::ndtr;
use crate::rank::{Ranks, rankdata};

/// The result of [`kruskal`]: the tie-corrected statistic, its χ² p-value and the degrees of
/// freedom (groups − 1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kruskal {
    pub h: f64,
    pub p: f64,
    pub df: usize,
}

/// The result of [`dunn`]: k × k matrices in group order. `z[i][j]` is |R̄ᵢ − R̄ⱼ| over its
/// standard error, `p_raw` the two-sided normal p-values, `p_holm` the Holm-adjusted ones
/// (scikit-posthocs' result); the diagonals hold 0 (z) and 1 (p).
#[derive(Debug, Clone, PartialEq)]
pub struct Dunn {
    pub z: Vec<Vec<f64>>,
    pub p_raw: Vec<Vec<f64>>,
    pub p_holm: Vec<Vec<f64>>,
}

struct Pooled {
    sizes: Vec<usize>,
    ranks: Ranks,
    n: f64,
}

fn pool<G: AsRef<[f64]>>(groups: &[G]) -> Result<Pooled, StatsError> {
    if groups.len() < 2 {
        return Err(StatsError::TooFew {
            what: "groups".into(),
            need: 2,
            got: groups.len(),
        });
    }
    let mut all = Vec::new();
    let mut sizes = Vec::with_capacity(groups.len());
    for (i, g) in groups.iter().enumerate() {
        let g = g.as_ref();
        check_sample(&format!("group {}", i + 1), g)?;
        sizes.push(g.len());
        all.extend_from_slice(g);
    }
    let n = all.len() as f64;
    Ok(Pooled {
        sizes,
        ranks: rankdata(&all),
        n,
    })
}

/// The sums of ranks of every group, in order.
fn rank_sums(p: &Pooled) -> Vec<f64> {
    let mut start = 0;
    p.sizes
        .iter()
        .map(|&len| {
            let s = p.ranks.ranks[start..start + len].iter().sum();
            start += len;
            s
        })
        .collect()
}

/// Kruskal–Wallis H test of two or more groups, as `scipy.stats.kruskal(*groups)`. All values
/// identical is an error, as in scipy.
pub fn kruskal<G: AsRef<[f64]>>(groups: &[G]) -> Result<Kruskal, StatsError> {
    let p = pool(groups)?;
    let n = p.n;
    let ties = 1.0 - p.ranks.tie_term() / (n * n * n - n);
    if p.ranks.ties.len() == 1 || ties == 0.0 || !ties.is_finite() {
        return Err(StatsError::AllIdentical {
            what: "Kruskal-Wallis".into(),
        });
    }
    let ssbn: f64 = rank_sums(&p)
        .iter()
        .zip(&p.sizes)
        .map(|(r, &len)| r * r / len as f64)
        .sum();
    let h = (12.0 / (n * (n + 1.0)) * ssbn - 3.0 * (n + 1.0)) / ties;
    let df = groups.len() - 1;
    let chi2 = ChiSquared::new(df as f64).map_err(|e| StatsError::Report(e.to_string()))?;
    Ok(Kruskal {
        h,
        p: chi2.sf(h),
        df,
    })
}

/// Dunn's test for every pair of groups with the Holm adjustment, as
/// `scikit_posthocs.posthoc_dunn(groups, p_adjust='holm')`.
pub fn dunn<G: AsRef<[f64]>>(groups: &[G]) -> Result<Dunn, StatsError> {
    let p = pool(groups)?;
    let n = p.n;
    let k = groups.len();
    let ties = p.ranks.tie_term() / (12.0 * (n - 1.0));
    // all values identical: no spread of ranks, z would be 0/0 (scikit-posthocs gives NaN)
    if p.ranks.ties.len() == 1 {
        return Err(StatsError::AllIdentical {
            what: "Dunn".into(),
        });
    }
    let means: Vec<f64> = rank_sums(&p)
        .iter()
        .zip(&p.sizes)
        .map(|(r, &len)| r / len as f64)
        .collect();
    let mut z = vec![vec![0.0; k]; k];
    let mut p_raw = vec![vec![1.0; k]; k];
    let mut pairs = Vec::with_capacity(k * (k - 1) / 2);
    for i in 0..k {
        for j in i + 1..k {
            let b = 1.0 / p.sizes[i] as f64 + 1.0 / p.sizes[j] as f64;
            let zij = (means[i] - means[j]).abs() / ((n * (n + 1.0) / 12.0 - ties) * b).sqrt();
            let pij = 2.0 * ndtr(-zij.abs());
            z[i][j] = zij;
            z[j][i] = zij;
            p_raw[i][j] = pij;
            p_raw[j][i] = pij;
            pairs.push((i, j));
        }
    }
    let raw: Vec<f64> = pairs.iter().map(|&(i, j)| p_raw[i][j]).collect();
    let adjusted = holm(&raw);
    let mut p_holm = vec![vec![1.0; k]; k];
    for (&(i, j), &q) in pairs.iter().zip(&adjusted) {
        p_holm[i][j] = q;
        p_holm[j][i] = q;
    }
    Ok(Dunn { z, p_raw, p_holm })
}

/// Holm's step-down adjustment of `p` (returned in the input order): sorted ascending, the i-th
/// smallest (0-based) times m − i, a running maximum, capped at 1 — statsmodels'
/// `multipletests(p, method='holm')[1]`. NaN stays NaN.
pub fn holm(p: &[f64]) -> Vec<f64> {
    let m = p.len();
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by(|&a, &b| p[a].total_cmp(&p[b]));
    let mut out = vec![0.0; m];
    let mut running = f64::NEG_INFINITY;
    for (rank, &idx) in order.iter().enumerate() {
        let q = p[idx] * (m - rank) as f64;
        running = if q.is_nan() { q } else { running.max(q) };
        out[idx] = running.min(1.0);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn holm_steps_down_and_caps() {
        let q = holm(&[0.01, 0.04, 0.03, 0.5]);
        let want = [0.04, 0.09, 0.09, 0.5];
        for (a, b) in q.iter().zip(want) {
            assert!((a - b).abs() < 1e-15, "{q:?}");
        }
        assert_eq!(holm(&[0.6, 0.7]), vec![1.0, 1.0]);
        assert!(holm(&[]).is_empty());
    }

    #[test]
    fn identical_values_are_refused() {
        let g = [vec![1.0, 1.0], vec![1.0, 1.0, 1.0]];
        assert!(matches!(kruskal(&g), Err(StatsError::AllIdentical { .. })));
        assert!(matches!(dunn(&g), Err(StatsError::AllIdentical { .. })));
        assert!(kruskal(&[vec![1.0]]).is_err());
        assert!(dunn(&[vec![1.0], vec![]]).is_err());
    }

    #[test]
    fn dunn_is_symmetric_with_unit_diagonal() {
        let g = [
            vec![1.0, 2.0, 3.0],
            vec![4.0, 5.0, 6.0],
            vec![2.5, 3.5, 7.0],
        ];
        let d = dunn(&g).expect("valid");
        for i in 0..3 {
            assert_eq!(d.p_holm[i][i], 1.0);
            for j in 0..3 {
                assert_eq!(d.p_holm[i][j], d.p_holm[j][i]);
                assert!(d.p_holm[i][j] >= d.p_raw[i][j]);
            }
        }
    }
}
