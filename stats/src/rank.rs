//! Average ranks with the sizes of the tie groups: `scipy.stats.rankdata(method='average')` and
//! the tie counts scipy's tests read from it.

/// The ranks of a sample (1-based, ties get the mean of their positions) and the size of every
/// group of equal values, in ascending order of value (groups of one included).
#[derive(Debug, Clone, PartialEq)]
pub struct Ranks {
    pub ranks: Vec<f64>,
    pub ties: Vec<usize>,
}

impl Ranks {
    /// Σ (t³ − t) over the tie groups, the term of every tie correction.
    pub fn tie_term(&self) -> f64 {
        self.ties
            .iter()
            .map(|&t| {
                let t = t as f64;
                t * t * t - t
            })
            .sum()
    }

    /// Whether any two values are equal.
    pub fn has_ties(&self) -> bool {
        self.ties.iter().any(|&t| t > 1)
    }
}

/// Ranks `x` as scipy's `rankdata(x, method='average')`. Values must be finite (the tests check
/// before they rank); NaN would sort as the largest.
pub fn rankdata(x: &[f64]) -> Ranks {
    let mut order: Vec<usize> = (0..x.len()).collect();
    order.sort_by(|&i, &j| x[i].total_cmp(&x[j]));
    let mut ranks = vec![0.0; x.len()];
    let mut ties = Vec::new();
    let mut start = 0;
    while start < order.len() {
        let mut end = start + 1;
        // -0.0 and 0.0 are equal values, as in numpy
        while end < order.len() && x[order[end]] == x[order[start]] {
            end += 1;
        }
        // positions start+1 ..= end, mean (start + 1 + end) / 2
        let r = (start + 1 + end) as f64 / 2.0;
        for &i in &order[start..end] {
            ranks[i] = r;
        }
        ties.push(end - start);
        start = end;
    }
    Ranks { ranks, ties }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ties_get_the_mean_position() {
        let r = rankdata(&[3.0, 1.0, 3.0, 2.0, 3.0]);
        assert_eq!(r.ranks, vec![4.0, 1.0, 4.0, 2.0, 4.0]);
        assert_eq!(r.ties, vec![1, 1, 3]);
        assert_eq!(r.tie_term(), 24.0);
        assert!(r.has_ties());
        assert!(!rankdata(&[0.5, -1.0]).has_ties());
    }

    #[test]
    fn signed_zeros_tie() {
        let r = rankdata(&[0.0, -0.0, 1.0]);
        assert_eq!(r.ranks, vec![1.5, 1.5, 3.0]);
    }
}
