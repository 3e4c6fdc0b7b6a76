//! The Mann–Whitney U (Wilcoxon rank-sum) test as `scipy.stats.mannwhitneyu` with
//! `method='auto'` and `use_continuity=True`: the exact null distribution of U when one sample
//! has at most 8 values and nothing is tied, otherwise the normal approximation with tie and
//! continuity corrections.

use crate::error::{StatsError, check_sample};
use crate::rank::rankdata;

/// The alternative hypothesis, as scipy's `alternative` argument.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Alternative {
    /// The distributions differ (scipy's default).
    #[default]
    TwoSided,
    /// The first sample's distribution is stochastically less than the second's.
    Less,
    /// The first sample's distribution is stochastically greater than the second's.
    Greater,
}

/// Which null distribution gave the p-value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MwuMethod {
    /// The exact distribution of U (small samples, no ties).
    Exact,
    /// The normal approximation with tie and continuity corrections.
    Asymptotic,
}

/// The result of [`mann_whitney_u`]: `u1` is scipy's `statistic` (U of the first sample).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MannWhitney {
    pub u1: f64,
    pub p: f64,
    pub method: MwuMethod,
}

/// Two-sided Mann–Whitney U test of `a` against `b`, as `scipy.stats.mannwhitneyu(a, b)`.
pub fn mann_whitney_u(a: &[f64], b: &[f64]) -> Result<MannWhitney, StatsError> {
    mann_whitney_u_with(a, b, Alternative::TwoSided)
}

/// The Mann–Whitney U test with the given alternative (scipy's `method='auto'`).
pub fn mann_whitney_u_with(
    a: &[f64],
    b: &[f64],
    alternative: Alternative,
) -> Result<MannWhitney, StatsError> {
    check_sample("first sample", a)?;
    check_sample("second sample", b)?;
    let (n1, n2) = (a.len(), b.len());
    let all: Vec<f64> = a.iter().chain(b).copied().collect();
    let ranks = rankdata(&all);
    let r1: f64 = ranks.ranks[..n1].iter().sum();
    let (n1f, n2f) = (n1 as f64, n2 as f64);
    let u1 = r1 - n1f * (n1f + 1.0) / 2.0;
    let u2 = n1f * n2f - u1;
    let (u, factor) = match alternative {
        Alternative::Greater => (u1, 1.0),
        Alternative::Less => (u2, 1.0),
        Alternative::TwoSided => (u1.max(u2), 2.0),
    };
    // scipy's _mwu_choose_method: both above 8 → asymptotic; any tie → asymptotic; else exact
    let method = if (n1 > 8 && n2 > 8) || ranks.has_ties() {
        MwuMethod::Asymptotic
    } else {
        MwuMethod::Exact
    };
    let sf = match method {
        MwuMethod::Exact => {
            // without ties U is a whole number in 0 ..= n1·n2
            exact_sf(n1, n2, u.round() as usize)
        }
        MwuMethod::Asymptotic => {
            let n = n1f + n2f;
            let mu = n1f * n2f / 2.0;
            let s = (n1f * n2f / 12.0 * ((n + 1.0) - ranks.tie_term() / (n * (n - 1.0)))).sqrt();
            let z = (u - mu - 0.5) / s;
            if z.is_nan() { 1.0 } else { ndtr(-z) }
        }
    };
    Ok(MannWhitney {
        u1,
        p: (sf * factor).clamp(0.0, 1.0),
        method,
    })
}

/// The standard normal CDF as scipy's `special.ndtr` (cephes): erf near 0, erfc in the tails.
/// `libm`'s erf/erfc are used rather than statrs' `Normal`, whose erfc is off by up to ~1e-10
/// relative in [0.5, 110): it carries Boost's single-precision offsets as double literals.
pub(crate) fn ndtr(a: f64) -> f64 {
    let x = a * std::f64::consts::FRAC_1_SQRT_2;
    let z = x.abs();
    if z < std::f64::consts::FRAC_1_SQRT_2 {
        0.5 + 0.5 * libm::erf(x)
    } else {
        let y = 0.5 * libm::erfc(z);
        if x > 0.0 { 1.0 - y } else { y }
    }
}

/// P(U ≥ k) under the null hypothesis for samples of sizes n1 and n2 without ties: the number
/// of arrangements with U ≥ k over C(n1 + n2, n1), counted exactly in integers (floating point
/// only past 2¹²⁷ arrangements).
fn exact_sf(n1: usize, n2: usize, k: usize) -> f64 {
    let (m, n) = (n1.min(n2), n1.max(n2));
    let top = m * n;
    if k == 0 {
        return 1.0;
    }
    if k > top {
        return 0.0;
    }
    // by symmetry, #{U ≥ k} = #{U ≤ top − k}
    let upto = top - k;
    match counts_i128(m, n) {
        Some(c) => {
            let total: i128 = c.iter().sum();
            let tail: i128 = c[..=upto].iter().sum();
            tail as f64 / total as f64
        }
        None => {
            let c = counts_f64(m, n);
            let total: f64 = c.iter().sum();
            c[..=upto].iter().sum::<f64>() / total
        }
    }
}

/// The coefficients of the Gaussian binomial [m + n choose m]_q = Π_{i=1..m} (1 − q^{n+i}) /
/// (1 − q^i): entry u is the number of arrangements with U = u. None on overflow.
fn counts_i128(m: usize, n: usize) -> Option<Vec<i128>> {
    let top = m * n;
    let mut c = vec![0i128; top + 1];
    c[0] = 1;
    for i in 1..=m {
        let a = n + i;
        for k in (a..=top).rev() {
            c[k] = c[k].checked_sub(c[k - a])?;
        }
        for k in i..=top {
            c[k] = c[k].checked_add(c[k - i])?;
        }
    }
    Some(c)
}

fn counts_f64(m: usize, n: usize) -> Vec<f64> {
    let top = m * n;
    let mut c = vec![0f64; top + 1];
    c[0] = 1.0;
    for i in 1..=m {
        let a = n + i;
        for k in (a..=top).rev() {
            c[k] -= c[k - a];
        }
        for k in i..=top {
            c[k] += c[k - i];
        }
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_counts_are_the_gaussian_binomial() {
        // [4 choose 2]_q = 1 + q + 2q² + q³ + q⁴
        assert_eq!(counts_i128(2, 2), Some(vec![1, 1, 2, 1, 1]));
        let c = counts_i128(3, 5).expect("small");
        assert_eq!(c.iter().sum::<i128>(), 56);
        assert_eq!(counts_f64(3, 5).iter().sum::<f64>(), 56.0);
    }

    #[test]
    fn complete_separation_is_the_smallest_exact_p() {
        // U1 = 0 of 3 × 3: two-sided p = 2 / C(6, 3)
        let r = mann_whitney_u(&[1.0, 2.0, 3.0], &[4.0, 5.0, 6.0]).expect("valid");
        assert_eq!(r.method, MwuMethod::Exact);
        assert_eq!(r.u1, 0.0);
        assert!((r.p - 0.1).abs() < 1e-15, "{}", r.p);
    }

    #[test]
    fn all_tied_gives_one() {
        let r = mann_whitney_u(&[1.0; 10], &[1.0; 10]).expect("valid");
        assert_eq!(r.p, 1.0);
        assert_eq!(r.method, MwuMethod::Asymptotic);
    }

    #[test]
    fn bad_input_is_refused() {
        assert!(mann_whitney_u(&[], &[1.0]).is_err());
        assert!(mann_whitney_u(&[f64::NAN], &[1.0]).is_err());
    }
}
