//! Descriptive statistics of one sample for the tables and the box plots: mean, sample standard
//! deviation (n − 1), median and quartiles by linear interpolation (numpy's default
//! `percentile`, the one matplotlib's box plots use).

use crate::error::{StatsError, check_sample};

/// The summary of one sample. `sd` is the sample standard deviation (n − 1 in the denominator;
/// 0 for a single value).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Describe {
    pub n: usize,
    pub mean: f64,
    pub sd: f64,
    pub median: f64,
    pub q1: f64,
    pub q3: f64,
    pub min: f64,
    pub max: f64,
}

/// Describes a non-empty finite sample.
pub fn describe(x: &[f64]) -> Result<Describe, StatsError> {
    check_sample("sample", x)?;
    let n = x.len();
    let mean = x.iter().sum::<f64>() / n as f64;
    let sd = if n > 1 {
        (x.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1) as f64).sqrt()
    } else {
        0.0
    };
    let mut s = x.to_vec();
    s.sort_by(f64::total_cmp);
    Ok(Describe {
        n,
        mean,
        sd,
        median: quantile_sorted(&s, 0.5),
        q1: quantile_sorted(&s, 0.25),
        q3: quantile_sorted(&s, 0.75),
        min: s[0],
        max: s[n - 1],
    })
}

/// The q-quantile (0 ≤ q ≤ 1) of a non-empty finite sample, numpy's `percentile(x, 100 q)`
/// with linear interpolation.
pub fn quantile(x: &[f64], q: f64) -> Result<f64, StatsError> {
    check_sample("sample", x)?;
    let mut s = x.to_vec();
    s.sort_by(f64::total_cmp);
    Ok(quantile_sorted(&s, q.clamp(0.0, 1.0)))
}

pub(crate) fn quantile_sorted(s: &[f64], q: f64) -> f64 {
    let pos = q * (s.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    let frac = pos - lo as f64;
    let diff = s[hi] - s[lo];
    // numpy's _lerp: from the nearer end, so q = 1 gives the maximum exactly
    if frac >= 0.5 {
        s[hi] - diff * (1.0 - frac)
    } else {
        s[lo] + diff * frac
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quartiles_interpolate_like_numpy() {
        // numpy.percentile([1, 2, 3, 4], [25, 50, 75]) = [1.75, 2.5, 3.25]
        let d = describe(&[4.0, 1.0, 3.0, 2.0]).expect("valid");
        assert_eq!((d.q1, d.median, d.q3), (1.75, 2.5, 3.25));
        assert_eq!((d.min, d.max, d.n), (1.0, 4.0, 4));
        assert!((d.sd - (5.0f64 / 3.0).sqrt()).abs() < 1e-15);
        assert_eq!(describe(&[7.0]).expect("valid").sd, 0.0);
        assert!(describe(&[]).is_err());
        assert_eq!(quantile(&[1.0, 2.0, 3.0], 0.5), Ok(2.0));
    }
}
