//! One multi-layer perceptron with its forward and backward passes written out: the building
//! block of both reward models.
//!
//! Parameters live in one flat `Vec<f32>`, layer after layer, each linear layer as PyTorch
//! stores it (`weight [out, in]`, then `bias [out]`), so a layer's state-dict key
//! (`0.weight`, `2.bias`, … — PyTorch's `nn.Sequential` numbering, activations taking the odd
//! indices) and its tensor are those of the paper's code. Matrix products run on
//! `dropj_kernels::linalg::matmul` (the `gemm` crate, single-threaded per call); callers
//! parallelise over members and row chunks.

use dropj_kernels::Slot;
use dropj_kernels::linalg::{Op, matmul};
use dropj_kernels::packed::{Packed, matmul_packed};
use rand::Rng;

/// The activation after every hidden linear layer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Hidden {
    /// `max(x, 0) + slope · min(x, 0)` (PyTorch's default slope is 0.01).
    LeakyRelu(f32),
    /// `max(x, 0)`.
    Relu,
}

/// What follows the last linear layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Output {
    /// `tanh`, so every output lies in (−1, 1) (the preference model's per-step reward).
    Tanh,
    /// Nothing: the outputs are logits (the sparse classifier).
    Linear,
}

/// The shape of an MLP: layer widths from input to output, the hidden activation and the
/// output map.
#[derive(Debug, Clone, PartialEq)]
pub struct MlpSpec {
    /// `[d_in, h_1, …, d_out]`.
    pub widths: Vec<usize>,
    /// Activation after every linear layer except the last.
    pub hidden: Hidden,
    /// Map after the last linear layer.
    pub output: Output,
}

impl MlpSpec {
    /// Number of linear layers.
    pub fn layers(&self) -> usize {
        self.widths.len() - 1
    }

    /// Input width.
    pub fn input(&self) -> usize {
        self.widths[0]
    }

    /// Output width.
    pub fn output_width(&self) -> usize {
        self.widths[self.widths.len() - 1]
    }

    /// Where each weight and bias sits in the flat vector, named as PyTorch's `nn.Sequential`
    /// names them (linear layer `l` is module `2l`).
    pub fn slots(&self) -> Vec<Slot> {
        let mut out = Vec::new();
        let mut offset = 0;
        for l in 0..self.layers() {
            let (i, o) = (self.widths[l], self.widths[l + 1]);
            out.push(Slot {
                name: format!("{}.weight", 2 * l),
                offset,
                shape: vec![o, i],
            });
            offset += o * i;
            out.push(Slot {
                name: format!("{}.bias", 2 * l),
                offset,
                shape: vec![o],
            });
            offset += o;
        }
        out
    }

    /// Total parameter count.
    pub fn param_count(&self) -> usize {
        self.widths.windows(2).map(|w| w[0] * w[1] + w[1]).sum()
    }

    /// Multiply-adds of one row's forward pass (the weights' count: each is used once).
    pub fn macs(&self) -> usize {
        self.widths.windows(2).map(|w| w[0] * w[1]).sum()
    }

    /// Parameters initialised as PyTorch's `nn.Linear` does: weight and bias uniform in
    /// ±1/√fan_in.
    pub fn init(&self, rng: &mut impl Rng) -> Vec<f32> {
        let mut p = Vec::with_capacity(self.param_count());
        for w in self.widths.windows(2) {
            let bound = 1.0 / (w[0] as f32).sqrt();
            for _ in 0..w[0] * w[1] + w[1] {
                p.push(rng.random_range(-bound..bound));
            }
        }
        p
    }

    fn act(&self, x: f32) -> f32 {
        match self.hidden {
            Hidden::LeakyRelu(s) => {
                if x > 0.0 {
                    x
                } else {
                    s * x
                }
            }
            Hidden::Relu => x.max(0.0),
        }
    }

    /// What follows a linear layer, in place: the hidden activation, or after the last layer
    /// the output map (both forward passes use it).
    fn activate(&self, last: bool, y: &mut [f32]) {
        if !last {
            for v in y.iter_mut() {
                *v = self.act(*v);
            }
        } else if self.output == Output::Tanh {
            for v in y.iter_mut() {
                *v = v.tanh();
            }
        }
    }

    /// The activation's slope, read from its output (both activations keep the sign of a
    /// positive input and map the rest to ≤ 0, so y > 0 exactly when the input was > 0).
    fn act_grad(&self, y: f32) -> f32 {
        match self.hidden {
            Hidden::LeakyRelu(s) => {
                if y > 0.0 {
                    1.0
                } else {
                    s
                }
            }
            Hidden::Relu => {
                if y > 0.0 {
                    1.0
                } else {
                    0.0
                }
            }
        }
    }

    /// Forward pass over `n` rows (`x` is `[n, d_in]` row-major); returns the `[n, d_out]`
    /// outputs and, when `keep` is set, what [`MlpSpec::backward`] needs besides `x` itself.
    pub fn forward(&self, params: &[f32], x: &[f32], n: usize, keep: bool) -> (Vec<f32>, Tape) {
        debug_assert_eq!(params.len(), self.param_count());
        debug_assert_eq!(x.len(), n * self.input());
        let mut tape = Tape {
            n,
            hidden: Vec::new(),
        };
        let mut cur: Option<Vec<f32>> = None;
        let mut off = 0;
        let last = self.layers() - 1;
        for l in 0..self.layers() {
            let (i, o) = (self.widths[l], self.widths[l + 1]);
            let w = &params[off..off + o * i];
            let b = &params[off + o * i..off + o * i + o];
            off += o * i + o;
            let mut y = vec![0f32; n * o];
            for row in y.chunks_exact_mut(o) {
                row.copy_from_slice(b);
            }
            let input = cur.as_deref().unwrap_or(x);
            matmul(n, o, i, input, Op::N, w, Op::T, &mut y, true);
            self.activate(l == last, &mut y);
            if let Some(prev) = cur.replace(y)
                && keep
            {
                tape.hidden.push(prev);
            }
        }
        (cur.unwrap_or_default(), tape)
    }

    /// `params`' weights packed once for inference ([`PackedMlp::forward`]): a planner
    /// scores ~90 rows per call, where `gemm`'s repacking of every weight on every call took
    /// a fifth of the product's time.
    ///
    /// # Panics
    /// If `params` is not [`MlpSpec::param_count`] long (a programming error).
    pub fn pack(&self, params: &[f32]) -> PackedMlp {
        assert_eq!(
            params.len(),
            self.param_count(),
            "MlpSpec::pack: parameters"
        );
        let mut layers = Vec::with_capacity(self.layers());
        let mut off = 0;
        for l in 0..self.layers() {
            let (i, o) = (self.widths[l], self.widths[l + 1]);
            let w = Packed::from_nk(&params[off..off + o * i], o, i);
            let b = params[off + o * i..off + o * i + o].to_vec();
            off += o * i + o;
            layers.push((w, b));
        }
        PackedMlp {
            spec: self.clone(),
            layers,
        }
    }

    /// Backward pass: given the forward's input `x`, `out` and `tape`, and dL/d(out)
    /// (`[n, d_out]`), adds dL/dθ into `grad` (flat, like the parameters) and returns dL/dx
    /// (`[n, d_in]`) when `want_input` is set.
    #[allow(clippy::too_many_arguments)]
    pub fn backward(
        &self,
        params: &[f32],
        x: &[f32],
        tape: &Tape,
        out: &[f32],
        d_out: &[f32],
        grad: &mut [f32],
        want_input: bool,
    ) -> Option<Vec<f32>> {
        let n = tape.n;
        let slots = self.slots();
        // dL/d(pre-activation of the last layer)
        let mut d: Vec<f32> = match self.output {
            Output::Tanh => out
                .iter()
                .zip(d_out)
                .map(|(y, g)| g * (1.0 - y * y))
                .collect(),
            Output::Linear => d_out.to_vec(),
        };
        for l in (0..self.layers()).rev() {
            let (i, o) = (self.widths[l], self.widths[l + 1]);
            let (ws, bs) = (&slots[2 * l], &slots[2 * l + 1]);
            let input: &[f32] = if l == 0 { x } else { &tape.hidden[l - 1] };
            // dW [o, i] += dᵀ [o, n] · input [n, i]
            matmul(
                o,
                i,
                n,
                &d,
                Op::T,
                input,
                Op::N,
                &mut grad[ws.range()],
                true,
            );
            let gb = &mut grad[bs.range()];
            for row in d.chunks_exact(o) {
                for (g, v) in gb.iter_mut().zip(row) {
                    *g += v;
                }
            }
            if l == 0 && !want_input {
                return None;
            }
            // dL/d(input) [n, i] = d [n, o] · W [o, i]
            let mut dx = vec![0f32; n * i];
            matmul(
                n,
                i,
                o,
                &d,
                Op::N,
                &params[ws.range()],
                Op::N,
                &mut dx,
                false,
            );
            if l == 0 {
                return Some(dx);
            }
            for (g, &y) in dx.iter_mut().zip(&tape.hidden[l - 1]) {
                *g *= self.act_grad(y);
            }
            d = dx;
        }
        None
    }
}

/// An MLP's weights packed for inference ([`MlpSpec::pack`]); the same outputs as
/// [`MlpSpec::forward`] up to the order of the sums.
#[derive(Debug, Clone)]
pub struct PackedMlp {
    spec: MlpSpec,
    /// Per linear layer: its weight packed, and its bias.
    layers: Vec<(Packed, Vec<f32>)>,
}

impl PackedMlp {
    /// The shape.
    pub fn spec(&self) -> &MlpSpec {
        &self.spec
    }

    /// Forward pass over `n` rows (`x` is `[n, d_in]` row-major): the `[n, d_out]` outputs.
    ///
    /// # Panics
    /// If `x` holds fewer than `n · d_in` values (a programming error).
    pub fn forward(&self, x: &[f32], n: usize) -> Vec<f32> {
        let last = self.layers.len().saturating_sub(1);
        let mut cur: Vec<f32> = Vec::new();
        for (l, (w, b)) in self.layers.iter().enumerate() {
            let mut y = vec![0f32; n * w.n()];
            for row in y.chunks_exact_mut(w.n()) {
                row.copy_from_slice(b);
            }
            matmul_packed(n, if l == 0 { x } else { &cur }, w, &mut y);
            self.spec.activate(l == last, &mut y);
            cur = y;
        }
        cur
    }
}

/// What a forward pass keeps for the backward pass: each hidden layer's activations (the
/// inputs of the layers after the first; the activations' slopes are read from them).
#[derive(Debug, Default)]
pub struct Tape {
    n: usize,
    hidden: Vec<Vec<f32>>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn spec(hidden: Hidden, output: Output) -> MlpSpec {
        MlpSpec {
            widths: vec![5, 7, 6, 3],
            hidden,
            output,
        }
    }

    #[test]
    fn multiply_adds_are_the_weights_of_each_layer() {
        let s = spec(Hidden::Relu, Output::Linear);
        assert_eq!(s.macs(), 5 * 7 + 7 * 6 + 6 * 3);
        assert_eq!(s.param_count(), s.macs() + 7 + 6 + 3);
    }

    #[test]
    fn the_packed_forward_gives_the_forward_outputs() {
        for (hidden, output) in [
            (Hidden::LeakyRelu(0.01), Output::Tanh),
            (Hidden::Relu, Output::Linear),
        ] {
            let s = MlpSpec {
                widths: vec![37, 20, 17, 3],
                hidden,
                output,
            };
            let mut rng = ChaCha8Rng::seed_from_u64(5);
            let p = s.init(&mut rng);
            let packed = s.pack(&p);
            for n in [1, 6, 13] {
                let x: Vec<f32> = (0..n * 37).map(|_| rng.random_range(-2.0..2.0)).collect();
                let (want, _) = s.forward(&p, &x, n, false);
                let got = packed.forward(&x, n);
                assert_eq!(got.len(), want.len());
                for (g, w) in got.iter().zip(&want) {
                    assert!(
                        (g - w).abs() <= 1e-5 * w.abs().max(1.0),
                        "{n} rows: {g} vs {w}"
                    );
                }
            }
        }
    }

    /// The loss Σ c·y for fixed random c, in f64 through the same flat layout.
    fn loss64(s: &MlpSpec, p: &[f32], x: &[f32], n: usize, c: &[f32]) -> f64 {
        let mut cur: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
        let mut off = 0;
        for l in 0..s.layers() {
            let (i, o) = (s.widths[l], s.widths[l + 1]);
            let mut y = vec![0f64; n * o];
            for r in 0..n {
                for j in 0..o {
                    let mut acc = f64::from(p[off + o * i + j]);
                    for k in 0..i {
                        acc += f64::from(p[off + j * i + k]) * cur[r * i + k];
                    }
                    y[r * o + j] = if l + 1 < s.layers() {
                        match s.hidden {
                            Hidden::LeakyRelu(sl) => {
                                if acc > 0.0 {
                                    acc
                                } else {
                                    f64::from(sl) * acc
                                }
                            }
                            Hidden::Relu => acc.max(0.0),
                        }
                    } else if s.output == Output::Tanh {
                        acc.tanh()
                    } else {
                        acc
                    };
                }
            }
            off += o * i + o;
            cur = y;
        }
        cur.iter().zip(c).map(|(y, &c)| y * f64::from(c)).sum()
    }

    #[test]
    fn slots_follow_pytorch_sequential_names_and_count_the_papers_parameters() {
        let s = MlpSpec {
            widths: vec![547, 256, 256, 256, 1],
            hidden: Hidden::LeakyRelu(0.01),
            output: Output::Tanh,
        };
        assert_eq!(s.param_count(), 272_129);
        let names: Vec<String> = s.slots().iter().map(|s| s.name.clone()).collect();
        assert_eq!(names[0], "0.weight");
        assert_eq!(names[7], "6.bias");
        assert_eq!(s.slots()[0].shape, vec![256, 547]);
    }

    #[test]
    fn gradients_match_finite_differences() {
        for (hidden, output) in [
            (Hidden::LeakyRelu(0.01), Output::Tanh),
            (Hidden::Relu, Output::Linear),
        ] {
            let s = spec(hidden, output);
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            let p = s.init(&mut rng);
            let n = 4;
            let x: Vec<f32> = (0..n * 5).map(|_| rng.random_range(-1.0..1.0)).collect();
            let c: Vec<f32> = (0..n * 3).map(|_| rng.random_range(-1.0..1.0)).collect();
            let (out, tape) = s.forward(&p, &x, n, true);
            let mut g = vec![0f32; p.len()];
            let dx = s
                .backward(&p, &x, &tape, &out, &c, &mut g, true)
                .expect("dx");
            let h = 1e-3f32;
            for idx in (0..p.len()).step_by(3) {
                let mut a = p.clone();
                a[idx] += h;
                let mut b = p.clone();
                b[idx] -= h;
                let fd =
                    (loss64(&s, &a, &x, n, &c) - loss64(&s, &b, &x, n, &c)) / f64::from(2.0 * h);
                let an = f64::from(g[idx]);
                assert!(
                    (fd - an).abs() <= 2e-3 * fd.abs().max(1.0),
                    "{hidden:?} θ[{idx}]: analytic {an} vs finite difference {fd}"
                );
            }
            for idx in 0..x.len() {
                let mut a = x.clone();
                a[idx] += h;
                let mut b = x.clone();
                b[idx] -= h;
                let fd =
                    (loss64(&s, &p, &a, n, &c) - loss64(&s, &p, &b, n, &c)) / f64::from(2.0 * h);
                let an = f64::from(dx[idx]);
                assert!(
                    (fd - an).abs() <= 2e-3 * fd.abs().max(1.0),
                    "{hidden:?} x[{idx}]: analytic {an} vs finite difference {fd}"
                );
            }
        }
    }
}

/// An ensemble of members of one [`MlpSpec`]: their parameters, member after member. The
/// preference ensemble and the sparse-label classifier both hold one.
#[derive(Debug, Clone, PartialEq)]
pub struct Members {
    pub(crate) spec: MlpSpec,
    pub(crate) params: Vec<f32>,
    pub(crate) members: usize,
}

impl Members {
    /// `members` freshly initialised networks (PyTorch's `nn.Linear` initialisation, seeded).
    pub fn new(spec: MlpSpec, members: usize, seed: u64) -> Members {
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(seed);
        let params = (0..members).flat_map(|_| spec.init(&mut rng)).collect();
        Members {
            spec,
            params,
            members,
        }
    }

    /// From stored parameters; refuses a length that is not `members × param_count`.
    pub fn from_params(
        spec: MlpSpec,
        members: usize,
        params: Vec<f32>,
    ) -> Result<Members, crate::RewardError> {
        if members == 0 || params.len() != members * spec.param_count() {
            return Err(crate::RewardError::Config(format!(
                "{} parameters do not make {members} members of {} each",
                params.len(),
                spec.param_count()
            )));
        }
        Ok(Members {
            spec,
            params,
            members,
        })
    }

    /// Member `m`'s parameters.
    pub fn member(&self, m: usize) -> &[f32] {
        let n = self.spec.param_count();
        &self.params[m * n..(m + 1) * n]
    }
}
