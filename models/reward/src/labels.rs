//! Label sets as the trainers take them, checked on entry: preference pairs of two segments of
//! k rows each with a soft label μ = P(first ≻ second), and sparse per-step labels
//! (−1 grass/kerbs, 0 road, +10 new tile). A label that does not fit is refused with one line
//! and never stored.

use crate::{RewardError, check_rows};

/// Preference pairs: segment a and segment b (each `k` rows of `dim` values) and μ.
#[derive(Debug, Clone, PartialEq)]
pub struct PrefLabels {
    dim: usize,
    k: usize,
    /// `[n, k, dim]`.
    a: Vec<f32>,
    /// `[n, k, dim]`.
    b: Vec<f32>,
    mu: Vec<f32>,
}

impl PrefLabels {
    /// An empty set for rows of width `dim` and segments of `k` steps (the paper: k = 20).
    pub fn new(dim: usize, k: usize) -> PrefLabels {
        PrefLabels {
            dim,
            k,
            a: Vec::new(),
            b: Vec::new(),
            mu: Vec::new(),
        }
    }

    /// Adds one pair, or refuses it (wrong row width, wrong length, non-finite rows, μ not in
    /// [0, 1]) leaving the set unchanged.
    pub fn push(&mut self, seg_a: &[f32], seg_b: &[f32], mu: f32) -> Result<(), RewardError> {
        let index = self.mu.len();
        for (side, seg) in [("a", seg_a), ("b", seg_b)] {
            let what = format!("label {index} segment {side}");
            let steps = check_rows(&what, seg, self.dim)?;
            if steps != self.k {
                return Err(RewardError::SegmentLength {
                    what,
                    expected: self.k,
                    got: steps,
                });
            }
        }
        if !(0.0..=1.0).contains(&mu) {
            return Err(RewardError::Mu { index, value: mu });
        }
        self.a.extend_from_slice(seg_a);
        self.b.extend_from_slice(seg_b);
        self.mu.push(mu);
        Ok(())
    }

    /// Row width.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Every row of both sides, `[2 n k, dim]` as two slices (side a, then side b).
    pub fn rows(&self) -> [&[f32]; 2] {
        [&self.a, &self.b]
    }

    /// Applies `f` to every row of both sides in place (`f(row)`).
    pub fn map_rows(&mut self, mut f: impl FnMut(&mut [f32])) {
        let dim = self.dim.max(1);
        for r in self
            .a
            .chunks_exact_mut(dim)
            .chain(self.b.chunks_exact_mut(dim))
        {
            f(r);
        }
    }

    /// Segment length.
    pub fn k(&self) -> usize {
        self.k
    }

    /// Number of pairs.
    pub fn len(&self) -> usize {
        self.mu.len()
    }

    /// True when no pair is stored.
    pub fn is_empty(&self) -> bool {
        self.mu.is_empty()
    }

    /// Pair `i`: (segment a, segment b, μ).
    pub fn pair(&self, i: usize) -> (&[f32], &[f32], f32) {
        let s = self.k * self.dim;
        (
            &self.a[i * s..(i + 1) * s],
            &self.b[i * s..(i + 1) * s],
            self.mu[i],
        )
    }

    /// All μ in order.
    pub fn mus(&self) -> &[f32] {
        &self.mu
    }

    /// The pairs at `idx`, in that order, as a new set.
    pub fn subset(&self, idx: &[usize]) -> PrefLabels {
        let mut out = PrefLabels::new(self.dim, self.k);
        for &i in idx {
            let (a, b, mu) = self.pair(i);
            out.a.extend_from_slice(a);
            out.b.extend_from_slice(b);
            out.mu.push(mu);
        }
        out
    }
}

/// The three reward classes of the sparse model, in class-index order (−1 → 0, 0 → 1, +10 → 2).
pub const CLASS_REWARDS: [f32; 3] = [-1.0, 0.0, 10.0];

/// Sparse labels: one row of `dim` values and its class per labelled step.
#[derive(Debug, Clone, PartialEq)]
pub struct SparseLabels {
    dim: usize,
    x: Vec<f32>,
    class: Vec<usize>,
}

impl SparseLabels {
    /// An empty set for rows of width `dim`.
    pub fn new(dim: usize) -> SparseLabels {
        SparseLabels {
            dim,
            x: Vec::new(),
            class: Vec::new(),
        }
    }

    /// Adds one labelled row with its reward (−1, 0 or +10), or refuses it.
    pub fn push(&mut self, row: &[f32], reward: f32) -> Result<(), RewardError> {
        let index = self.class.len();
        let n = check_rows(&format!("label {index}"), row, self.dim)?;
        if n != 1 {
            return Err(RewardError::RowSize {
                what: format!("label {index}"),
                expected: self.dim,
                got: row.len(),
            });
        }
        let class = CLASS_REWARDS
            .iter()
            .position(|&r| r == reward)
            .ok_or(RewardError::Class {
                index,
                value: reward,
            })?;
        self.x.extend_from_slice(row);
        self.class.push(class);
        Ok(())
    }

    /// Row width.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Number of labelled rows.
    pub fn len(&self) -> usize {
        self.class.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.class.is_empty()
    }

    /// All rows, `[n, dim]`.
    pub fn rows(&self) -> &[f32] {
        &self.x
    }

    /// All class indices.
    pub fn classes(&self) -> &[usize] {
        &self.class
    }

    /// The rows at `idx`, in that order, as a new set.
    pub fn subset(&self, idx: &[usize]) -> SparseLabels {
        let mut out = SparseLabels::new(self.dim);
        for &i in idx {
            out.x
                .extend_from_slice(&self.x[i * self.dim..(i + 1) * self.dim]);
            out.class.push(self.class[i]);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_labels_are_refused_with_one_line_and_not_stored() {
        let mut l = PrefLabels::new(3, 2);
        let seg = [0.0f32; 6];
        l.push(&seg, &seg, 0.75).expect("good label");
        let e = l.push(&seg, &seg, 1.5).expect_err("μ > 1");
        assert_eq!(
            e.to_string(),
            "label 1: μ = 1.5 is not a probability in [0, 1]"
        );
        let e = l.push(&seg, &seg, f32::NAN).expect_err("NaN");
        assert!(e.to_string().contains("μ = NaN"), "{e}");
        let e = l.push(&seg, &[0.0; 5], 0.5).expect_err("row size");
        assert_eq!(
            e.to_string(),
            "label 1 segment b: 5 values are not whole rows of the model's input size 3"
        );
        let e = l.push(&[0.0; 9], &seg, 0.5).expect_err("segment length");
        assert!(e.to_string().contains("3 steps, but"), "{e}");
        let mut bad = seg;
        bad[4] = f32::INFINITY;
        let e = l.push(&seg, &bad, 0.5).expect_err("non-finite");
        assert!(e.to_string().contains("value 4 is inf"), "{e}");
        assert!(!e.to_string().contains('\n'));
        assert_eq!(l.len(), 1);

        let mut s = SparseLabels::new(2);
        s.push(&[1.0, 2.0], 10.0).expect("class +10");
        let e = s.push(&[1.0, 2.0], 5.0).expect_err("no such class");
        assert_eq!(
            e.to_string(),
            "label 1: reward 5 is none of the classes -1, 0, +10"
        );
        assert!(s.push(&[1.0, 2.0, 3.0], 0.0).is_err());
        assert_eq!(s.classes(), &[2]);
    }
}
