//! Spearman's rank correlation as `scipy.stats.spearmanr(a, b)`: the Pearson correlation of the
//! average ranks and its two-sided p-value from Student's t with n − 2 degrees of freedom. The
//! MPC diagnostics use it for the planning fidelity (dream scores against true returns).

use statrs::distribution::{ContinuousCDF, StudentsT};

use crate::error::{StatsError, check_sample};
use crate::rank::rankdata;

/// The result of [`spearman`]: ρ and its two-sided p-value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spearman {
    pub rho: f64,
    pub p: f64,
}

/// Spearman's ρ of paired samples. Needs at least 3 pairs; a constant sample is an error (scipy
/// returns NaN with a warning).
pub fn spearman(a: &[f64], b: &[f64]) -> Result<Spearman, StatsError> {
    check_sample("first sample", a)?;
    check_sample("second sample", b)?;
    if a.len() != b.len() {
        return Err(StatsError::LengthMismatch {
            what: "Spearman".into(),
            a: a.len(),
            b: b.len(),
        });
    }
    if a.len() < 3 {
        return Err(StatsError::TooFew {
            what: "Spearman pairs".into(),
            need: 3,
            got: a.len(),
        });
    }
    if a.iter().all(|&v| v == a[0]) || b.iter().all(|&v| v == b[0]) {
        return Err(StatsError::AllIdentical {
            what: "Spearman".into(),
        });
    }
    let ra = rankdata(a).ranks;
    let rb = rankdata(b).ranks;
    let rho = pearson(&ra, &rb).clamp(-1.0, 1.0);
    let dof = (a.len() - 2) as f64;
    let t = rho * (dof / ((rho + 1.0) * (1.0 - rho))).max(0.0).sqrt();
    let p = if t.is_infinite() {
        0.0
    } else {
        let dist = StudentsT::new(0.0, 1.0, dof).map_err(|e| StatsError::Report(e.to_string()))?;
        2.0 * dist.sf(t.abs())
    };
    Ok(Spearman { rho, p })
}

/// numpy's `corrcoef` of two series: centred cross product over the root of the centred squares.
fn pearson(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len() as f64;
    let mx = x.iter().sum::<f64>() / n;
    let my = y.iter().sum::<f64>() / n;
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (&a, &b) in x.iter().zip(y) {
        let (da, db) = (a - mx, b - my);
        sxy += da * db;
        sxx += da * da;
        syy += db * db;
    }
    sxy / (sxx * syy).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotone_is_one_with_p_zero() {
        let s = spearman(&[1.0, 2.0, 3.0, 4.0], &[10.0, 20.0, 25.0, 100.0]).expect("valid");
        assert_eq!(s.rho, 1.0);
        assert_eq!(s.p, 0.0);
        let s = spearman(&[1.0, 2.0, 3.0, 4.0], &[4.0, 3.0, 2.0, 1.0]).expect("valid");
        assert_eq!(s.rho, -1.0);
    }

    #[test]
    fn bad_input_is_refused() {
        assert!(spearman(&[1.0, 2.0], &[1.0, 2.0]).is_err());
        assert!(spearman(&[1.0, 2.0, 3.0], &[1.0, 2.0]).is_err());
        assert!(spearman(&[1.0, 1.0, 1.0], &[1.0, 2.0, 3.0]).is_err());
    }
}
