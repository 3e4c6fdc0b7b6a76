//! Hand-derived forward and backward passes of dropj's networks on the CPU.
//!
//! burn's CPU backend lowers every convolution through a generic path and records every LSTM
//! step as a graph of small ops; on two cores that made one training step 3–8× slower than
//! PyTorch (BENCHMARKS.md). This crate computes the same losses and the same gradients
//! directly: convolutions as im2col + one matrix product per sample, transposed convolutions as
//! the adjoint (matrix product + col2im), the LSTM with its gate gradients written out and the
//! recurrent products batched, all matrix products on the `gemm` crate (the one burn uses).
//! A batch is split across the rayon pool, one contiguous slice of samples per thread, and the
//! per-thread weight gradients are summed, so each thread runs single-threaded products on
//! cache-sized operands.
//!
//! Parameters live in flat `Vec<f32>`s in burn's layouts (so the world model copies them into
//! its burn modules for inference, checkpoints and the GPU path); every gradient is checked
//! against finite differences in the tests here and against burn's autodiff in the world-model
//! crate.

pub mod adam;
pub mod conv;
pub mod linalg;
pub mod mdn;
pub mod packed;
pub mod vae;

/// Shapes that do not fit together, found when a network is built or fed.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum KernelError {
    /// A layer or an input has the wrong size.
    #[error("{0}")]
    Shape(String),
}

/// Where one named parameter tensor sits in the flat parameter (and gradient) vector, in
/// burn's layouts: conv `[C_out, C_in, k, k]`, transposed conv `[C_in, C_out, k, k]`, linear
/// `[d_in, d_out]`, bias `[d_out]`. Both networks describe their parameters with it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Slot {
    /// burn's parameter path, e.g. `encoder.0.weight`.
    pub name: String,
    /// First element.
    pub offset: usize,
    /// Shape.
    pub shape: Vec<usize>,
}

impl Slot {
    /// Element count.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    /// True for a zero-sized tensor.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Its index range in the flat vector.
    pub fn range(&self) -> std::ops::Range<usize> {
        self.offset..self.offset + self.len()
    }
}

/// Below this, a gradient element is set to zero by [`flush_tiny`].
pub const TINY: f32 = 1e-30;

/// Zeroes every element with |v| < [`TINY`] (1e-30), in place.
///
/// Why: a trained MDN-RNN's mixture responsibilities, and a trained VAE's output gradient on
/// confidently black pixels (∝ y² for y → 0), underflow towards subnormal floats, and every FMA
/// that reads or writes a subnormal takes a microcode assist: measured here, a quick MDN-RNN
/// step went from 10 ms on fresh weights to 100 ms a few hundred steps into training, and late
/// VAE steps were ≈ 30 % slower.
/// Flushing the gradients that feed the matrix products keeps their operands normal; a gradient
/// of 1e-30 moves no Adam update (ε = 1e-5 dwarfs it). Done in plain code, not through the
/// MXCSR flush-to-zero mode, whose use Rust's documentation calls undefined behaviour.
pub fn flush_tiny(v: &mut [f32]) {
    for x in v {
        if x.abs() < TINY {
            *x = 0.0;
        }
    }
}

/// Splits `n` items into at most `parts` contiguous ranges of near-equal length (none empty).
pub fn split_ranges(n: usize, parts: usize) -> Vec<std::ops::Range<usize>> {
    let parts = parts.clamp(1, n.max(1));
    let base = n / parts;
    let extra = n % parts;
    let mut out = Vec::with_capacity(parts);
    let mut start = 0;
    for i in 0..parts {
        let len = base + usize::from(i < extra);
        if len == 0 {
            continue;
        }
        out.push(start..start + len);
        start += len;
    }
    out
}

#[cfg(test)]
pub(crate) mod testutil {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Deterministic values in [-scale, scale].
    pub fn rand_vec(n: usize, scale: f32, seed: u64) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n).map(|_| rng.random_range(-scale..scale)).collect()
    }

    /// Asserts |a − b| ≤ tol · max(1, |a|, |b|) element-wise, naming the first failure.
    pub fn assert_close(what: &str, a: &[f32], b: &[f32], tol: f32) {
        assert_eq!(a.len(), b.len(), "{what}: lengths differ");
        for (i, (&x, &y)) in a.iter().zip(b).enumerate() {
            let scale = 1f32.max(x.abs()).max(y.abs());
            assert!(
                (x - y).abs() <= tol * scale,
                "{what}[{i}]: {x} vs {y} (tol {tol})"
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flush_tiny_zeroes_only_what_is_below_the_threshold() {
        let mut v = vec![
            1e-31,
            -1e-31,
            1e-29,
            -2.0,
            0.0,
            f32::MIN_POSITIVE / 4.0,
            3e-30,
        ];
        flush_tiny(&mut v);
        assert_eq!(v, vec![0.0, 0.0, 1e-29, -2.0, 0.0, 0.0, 3e-30]);
    }

    #[test]
    fn split_ranges_cover_everything_once() {
        assert_eq!(split_ranges(32, 2), vec![0..16, 16..32]);
        assert_eq!(split_ranges(5, 2), vec![0..3, 3..5]);
        assert_eq!(split_ranges(1, 4), vec![0..1]);
        assert_eq!(split_ranges(0, 2), Vec::<std::ops::Range<usize>>::new());
    }
}
