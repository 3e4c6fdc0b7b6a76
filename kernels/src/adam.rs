//! Adam as burn 0.22's `AdamConfig::new()` applies it (β₁ 0.9, β₂ 0.999, ε 1e-5 added to
//! √v̂, bias-corrected moments, no weight decay), with optional element-wise value clipping of
//! the gradient first (burn's `GradientClippingConfig::Value`), over one flat parameter vector.

use rayon::prelude::*;

/// Adam state for one flat parameter vector.
#[derive(Debug, Clone, PartialEq)]
pub struct Adam {
    /// First moments.
    pub m: Vec<f32>,
    /// Second moments.
    pub v: Vec<f32>,
    /// Steps taken.
    pub t: u64,
    /// β₁.
    pub beta1: f32,
    /// β₂.
    pub beta2: f32,
    /// ε.
    pub eps: f32,
    /// Clip every gradient element to [−c, c] before the update.
    pub clip_value: Option<f32>,
}

impl Adam {
    /// Fresh state for `n` parameters with burn's defaults.
    pub fn new(n: usize, clip_value: Option<f32>) -> Adam {
        Adam {
            m: vec![0.0; n],
            v: vec![0.0; n],
            t: 0,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-5,
            clip_value,
        }
    }

    /// One update of `params` with `grads` at learning rate `lr`.
    ///
    /// # Panics
    /// If the lengths differ from the state's (a programming error).
    pub fn step(&mut self, params: &mut [f32], grads: &[f32], lr: f32) {
        assert_eq!(params.len(), self.m.len(), "adam: parameter count changed");
        assert_eq!(grads.len(), self.m.len(), "adam: gradient count differs");
        self.t += 1;
        let t = self.t as i32;
        let c1 = 1.0 - self.beta1.powi(t);
        let c2 = 1.0 - self.beta2.powi(t);
        let (b1, b2, eps) = (self.beta1, self.beta2, self.eps);
        let clip = self.clip_value.unwrap_or(f32::INFINITY);
        let update = |p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]| {
            for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
                let g = g.clamp(-clip, clip);
                *m = b1 * *m + (1.0 - b1) * g;
                *v = b2 * *v + (1.0 - b2) * g * g;
                let mh = *m / c1;
                let vh = *v / c2;
                *p -= lr * mh / (vh.sqrt() + eps);
            }
        };
        // Element-wise, so chunks run on the rayon pool: 3.3 M parameters (the CR VAE) take
        // 2.2–2.5 ms on 2 threads against 3.8–4.7 ms on one (`cargo bench -p dropj-kernels --bench kernels`).
        const CHUNK: usize = 1 << 16;
        params
            .par_chunks_mut(CHUNK)
            .zip(grads.par_chunks(CHUNK))
            .zip(self.m.par_chunks_mut(CHUNK))
            .zip(self.v.par_chunks_mut(CHUNK))
            .for_each(|(((p, g), m), v)| update(p, g, m, v));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_step_moves_each_parameter_by_about_lr_against_its_gradient() {
        let mut p = vec![1.0f32, -2.0, 0.5];
        let mut a = Adam::new(3, None);
        a.step(&mut p, &[0.3, -4.0, 0.0], 0.01);
        // m̂ = g, v̂ = g² → update g / (|g| + ε)
        assert!((p[0] - (1.0 - 0.01 * 0.3 / (0.3 + 1e-5))).abs() < 1e-6);
        assert!((p[1] - (-2.0 + 0.01 * 4.0 / (4.0 + 1e-5))).abs() < 1e-6);
        assert_eq!(p[2], 0.5);
    }

    #[test]
    fn value_clipping_limits_the_gradient_before_the_moments() {
        let mut a = Adam::new(1, Some(1.0));
        let mut p = vec![0.0f32];
        a.step(&mut p, &[50.0], 0.1);
        assert!((a.m[0] - 0.1).abs() < 1e-7, "m = (1 − β₁)·clip(g) = 0.1");
        assert!((a.v[0] - 0.001).abs() < 1e-7);
    }
}
