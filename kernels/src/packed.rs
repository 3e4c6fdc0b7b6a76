//! Products of a few rows with a fixed weight matrix, the shape of inference at control rate:
//! a rollout steps 5–15 rows through the LSTM, a reward member scores ~90, and the encoder's
//! last convolutions have 4–25 output positions.
//!
//! `gemm` packs both operands on every call; for a handful of rows that repacking of the
//! weights costs about as much as the product (on a 2-core EPYC, 6 rows through the 291 × 1024
//! gate matrix took 70–103 µs on `gemm` and 39–69 µs here; the kernels bench has the table).
//! Here the weights are packed once, when the model is loaded, into panels of [`NR`] output
//! columns laid out k-major, so a product streams each panel once per block of [`MR`] rows and
//! keeps the block's accumulators in registers. Where the CPU has AVX-512 (detected at run
//! time) a kernel written with its intrinsics runs 6-row blocks over 4 panels (24 of its 32
//! vector registers); elsewhere the inner loops are plain Rust, compiled by `multiversion` for
//! AVX2 + FMA (or NEON) where the CPU has them and for the baseline otherwise. Every
//! multiply-add is fused, in order of k, so the numbers are the same, bit for bit, on every
//! path (a test checks it); on an x86 CPU without FMA (none since 2013) the baseline's software
//! `fmaf` is slow but exact. On a 2-core AMD EPYC with AVX-512 the AVX-512 kernel ran the
//! reward members' 86-row layers at 182–188 GFLOP/s on one thread, against 69–85 for the AVX2
//! build (the kernels bench, `KERNELS_BENCH_PACKED_ONLY=1`).

use rayon::prelude::*;

/// Output columns per panel (two AVX2 vectors).
pub const NR: usize = 16;
/// Rows per register block.
pub const MR: usize = 6;
/// Up to this many rows, a product takes two panels at a time (3 rows over two panels would
/// need 12 accumulators and 4 weight vectors: more than AVX2's 16 registers).
const PAIR_ROWS: usize = 2;

/// A `k × n` right operand packed into `⌈n / NR⌉` panels of `k × NR` (columns past `n` zero).
#[derive(Debug, Clone, PartialEq)]
pub struct Packed {
    k: usize,
    n: usize,
    panels: Vec<f32>,
}

impl Packed {
    /// Packs `w`, stored row-major `k × n` (the right operand as stored, `Op::N`).
    ///
    /// # Panics
    /// If `w` holds fewer than `k · n` values (a programming error, never data).
    pub fn from_kn(w: &[f32], k: usize, n: usize) -> Packed {
        assert!(w.len() >= k * n, "Packed: {} < {k}×{n}", w.len());
        Packed::build(k, n, |kk, j| w[kk * n + j])
    }

    /// Packs `w`, stored row-major `n × k` and used transposed (a linear layer's `[out, in]`
    /// weight, or a convolution's `[c_out, c_in·k²]`).
    ///
    /// # Panics
    /// If `w` holds fewer than `n · k` values.
    pub fn from_nk(w: &[f32], n: usize, k: usize) -> Packed {
        assert!(w.len() >= k * n, "Packed: {} < {n}×{k}", w.len());
        Packed::build(k, n, |kk, j| w[j * k + kk])
    }

    fn build(k: usize, n: usize, at: impl Fn(usize, usize) -> f32) -> Packed {
        let np = n.div_ceil(NR);
        let mut panels = vec![0f32; np * k * NR];
        for (p, panel) in panels.chunks_exact_mut(k * NR).enumerate() {
            for (kk, row) in panel.chunks_exact_mut(NR).enumerate() {
                for (jj, v) in row.iter_mut().enumerate() {
                    let j = p * NR + jj;
                    if j < n {
                        *v = at(kk, j);
                    }
                }
            }
        }
        Packed { k, n, panels }
    }

    /// Inner dimension k.
    pub fn k(&self) -> usize {
        self.k
    }

    /// Output columns n.
    pub fn n(&self) -> usize {
        self.n
    }

    fn panel_count(&self) -> usize {
        self.n.div_ceil(NR)
    }
}

/// `C[m×n] += X[m×k] · B` on the calling thread, `X` and `C` row-major and contiguous.
///
/// # Panics
/// If `x` or `c` is shorter than its shape needs (a programming error, never data).
pub fn matmul_packed(m: usize, x: &[f32], b: &Packed, c: &mut [f32]) {
    check(m, x, b, c);
    panels(m, x, b, 0, b.panel_count(), c);
}

/// [`matmul_packed`] with the panels split into `parts` contiguous ranges run on the rayon
/// pool (for one large product that should use every core, e.g. an encoder layer).
///
/// # Panics
/// As [`matmul_packed`].
pub fn matmul_packed_par(m: usize, x: &[f32], b: &Packed, c: &mut [f32], parts: usize) {
    check(m, x, b, c);
    let np = b.panel_count();
    let parts = parts.clamp(1, np.max(1));
    if parts == 1 {
        panels(m, x, b, 0, np, c);
        return;
    }
    // Each part writes its own columns of C into a buffer of its own; they are copied back
    // after (C's rows interleave the parts' columns).
    let bounds: Vec<(usize, usize)> = (0..parts)
        .map(|i| (np * i / parts, np * (i + 1) / parts))
        .collect();
    let outs: Vec<Vec<f32>> = bounds
        .par_iter()
        .map(|&(p0, p1)| {
            let (j0, j1) = (p0 * NR, (p1 * NR).min(b.n));
            let w = j1 - j0;
            let mut part = vec![0f32; m * w];
            for (dst, src) in part.chunks_exact_mut(w.max(1)).zip(c.chunks_exact(b.n)) {
                dst.copy_from_slice(&src[j0..j1]);
            }
            panels_into(m, x, b, p0, p1, &mut part, w, j0);
            part
        })
        .collect();
    for (&(p0, p1), part) in bounds.iter().zip(&outs) {
        let (j0, j1) = (p0 * NR, (p1 * NR).min(b.n));
        let w = j1 - j0;
        if w == 0 {
            continue;
        }
        for (src, dst) in part.chunks_exact(w).zip(c.chunks_exact_mut(b.n)) {
            dst[j0..j1].copy_from_slice(src);
        }
    }
}

fn check(m: usize, x: &[f32], b: &Packed, c: &[f32]) {
    let fits = |len: usize, r: usize, cols: usize| r.checked_mul(cols).is_some_and(|n| len >= n);
    assert!(
        fits(x.len(), m, b.k),
        "matmul_packed: X has {} < {m}×{}",
        x.len(),
        b.k
    );
    assert!(
        fits(c.len(), m, b.n),
        "matmul_packed: C has {} < {m}×{}",
        c.len(),
        b.n
    );
}

fn panels(m: usize, x: &[f32], b: &Packed, p0: usize, p1: usize, c: &mut [f32]) {
    panels_into(m, x, b, p0, p1, c, b.n, 0);
}

/// Panels `p0..p1` of `B` into `c`, whose rows are `ldc` wide and start at column `j0` of the
/// product: on [`wide`]'s AVX-512 kernel where the CPU has it, else on the portable one.
#[allow(clippy::too_many_arguments)]
fn panels_into(
    m: usize,
    x: &[f32],
    b: &Packed,
    p0: usize,
    p1: usize,
    c: &mut [f32],
    ldc: usize,
    j0: usize,
) {
    #[cfg(target_arch = "x86_64")]
    if wide::panels_into(m, x, b, p0, p1, c, ldc, j0) {
        return;
    }
    panels_portable(m, x, b, p0, p1, c, ldc, j0);
}

/// [`panels_into`] in plain Rust, compiled for AVX2 + FMA, NEON and the baseline.
#[allow(clippy::too_many_arguments)]
#[multiversion::multiversion(targets("x86_64+avx2+fma", "aarch64+neon"))]
fn panels_portable(
    m: usize,
    x: &[f32],
    b: &Packed,
    p0: usize,
    p1: usize,
    c: &mut [f32],
    ldc: usize,
    j0: usize,
) {
    let k = b.k;
    if k == 0 {
        return;
    }
    let mut p = p0;
    while p < p1 {
        let jp = p * NR;
        if m <= PAIR_ROWS && p + 1 < p1 {
            // One or two rows: two panels at once, so that the block has 4 or 8 independent
            // accumulators (one row over one panel has 2, and waits on the FMA latency).
            let pa = &b.panels[p * k * NR..(p + 1) * k * NR];
            let pb = &b.panels[(p + 1) * k * NR..(p + 2) * k * NR];
            let mut acc = [[0f32; 2 * NR]; PAIR_ROWS];
            match m {
                2 => pair::<2>(k, x, pa, pb, &mut acc),
                _ => pair::<1>(k, x, pa, pb, &mut acc),
            }
            let width = (2 * NR).min(b.n - jp);
            for (i, a) in acc.iter().take(m).enumerate() {
                let off = i * ldc + jp - j0;
                for (o, v) in c[off..off + width].iter_mut().zip(a) {
                    *o += v;
                }
            }
            p += 2;
            continue;
        }
        let panel = &b.panels[p * k * NR..(p + 1) * k * NR];
        let width = NR.min(b.n - jp);
        let mut r = 0;
        while r < m {
            let rows = MR.min(m - r);
            let xs = &x[r * k..(r + rows) * k];
            let mut acc = [[0f32; NR]; MR];
            match rows {
                6 => block::<6>(k, xs, panel, &mut acc),
                5 => block::<5>(k, xs, panel, &mut acc),
                4 => block::<4>(k, xs, panel, &mut acc),
                3 => block::<3>(k, xs, panel, &mut acc),
                2 => block::<2>(k, xs, panel, &mut acc),
                _ => block::<1>(k, xs, panel, &mut acc),
            }
            for (i, a) in acc.iter().take(rows).enumerate() {
                let off = (r + i) * ldc + jp - j0;
                for (o, v) in c[off..off + width].iter_mut().zip(a) {
                    *o += v;
                }
            }
            r += rows;
        }
        p += 1;
    }
}

/// [`block`] for `R` ≤ [`PAIR_ROWS`] rows over two adjacent panels: the same sums, in the same order.
#[inline(always)]
fn pair<const R: usize>(
    k: usize,
    xs: &[f32],
    pa: &[f32],
    pb: &[f32],
    acc: &mut [[f32; 2 * NR]; PAIR_ROWS],
) {
    let mut a = [[0f32; 2 * NR]; R];
    let rows: [&[f32]; R] = std::array::from_fn(|i| &xs[i * k..(i + 1) * k]);
    for (kk, (wa, wb)) in pa
        .chunks_exact(NR)
        .zip(pb.chunks_exact(NR))
        .enumerate()
        .take(k)
    {
        for i in 0..R {
            let xv = rows[i][kk];
            for j in 0..NR {
                a[i][j] = xv.mul_add(wa[j], a[i][j]);
                a[i][NR + j] = xv.mul_add(wb[j], a[i][NR + j]);
            }
        }
    }
    acc[..R].copy_from_slice(&a);
}

/// `acc[i][j] = Σ_kk xs[i·k + kk] · panel[kk·NR + j]` for `R` rows, fused multiply-adds in
/// order of kk.
#[inline(always)]
fn block<const R: usize>(k: usize, xs: &[f32], panel: &[f32], acc: &mut [[f32; NR]; MR]) {
    let mut a = [[0f32; NR]; R];
    let rows: [&[f32]; R] = std::array::from_fn(|i| &xs[i * k..(i + 1) * k]);
    for (kk, w) in panel.chunks_exact(NR).enumerate().take(k) {
        for i in 0..R {
            let xv = rows[i][kk];
            for j in 0..NR {
                a[i][j] = xv.mul_add(w[j], a[i][j]);
            }
        }
    }
    acc[..R].copy_from_slice(&a);
}

/// The AVX-512 kernel. A panel's [`NR`] columns are one zmm vector, and AVX-512 has 32 of
/// them: a block is up to [`MR`] rows over [`wide::PANELS`] panels, 24 accumulators, where the
/// portable kernel's AVX2 build holds 12 in its 16 registers. Written with intrinsics because
/// the compiler's vectorisation of the portable loops at that width spilled the accumulators
/// (5–6 GFLOP/s against 60–70). Each output is the same chain of fused multiply-adds in order of
/// k as the portable kernel's, so both give the same sums, bit for bit.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod wide {
    use super::{MR, NR, Packed};
    use std::arch::x86_64::{
        __m512, _mm512_fmadd_ps, _mm512_loadu_ps, _mm512_set1_ps, _mm512_setzero_ps,
        _mm512_storeu_ps,
    };

    /// Panels per block.
    pub(super) const PANELS: usize = 4;

    /// [`super::panels_into`] on AVX-512; false (nothing done) where the CPU lacks it.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn panels_into(
        m: usize,
        x: &[f32],
        b: &Packed,
        p0: usize,
        p1: usize,
        c: &mut [f32],
        ldc: usize,
        j0: usize,
    ) -> bool {
        if !std::arch::is_x86_feature_detected!("avx512f") {
            return false;
        }
        // SAFETY: the CPU has AVX-512F, checked just above.
        unsafe { run(m, x, b, p0, p1, c, ldc, j0) };
        true
    }

    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx512f")]
    fn run(
        m: usize,
        x: &[f32],
        b: &Packed,
        p0: usize,
        p1: usize,
        c: &mut [f32],
        ldc: usize,
        j0: usize,
    ) {
        if b.k == 0 {
            return;
        }
        let mut p = p0;
        while p < p1 {
            let np = (p1 - p).min(PANELS);
            match np {
                4 => strip::<4>(m, x, b, p, c, ldc, j0),
                3 => strip::<3>(m, x, b, p, c, ldc, j0),
                2 => strip::<2>(m, x, b, p, c, ldc, j0),
                _ => strip::<1>(m, x, b, p, c, ldc, j0),
            }
            p += np;
        }
    }

    /// All `m` rows over panels `p..p + P`, in blocks of up to [`MR`] rows.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn strip<const P: usize>(
        m: usize,
        x: &[f32],
        b: &Packed,
        p: usize,
        c: &mut [f32],
        ldc: usize,
        j0: usize,
    ) {
        let k = b.k;
        let (ws, _) = b.panels[p * k * NR..(p + P) * k * NR].as_chunks::<NR>();
        let jp = p * NR;
        let width = (P * NR).min(b.n - jp);
        let mut r = 0;
        while r < m {
            let rows = MR.min(m - r);
            let xs = &x[r * k..(r + rows) * k];
            let mut acc = [[[0f32; NR]; P]; MR];
            match rows {
                6 => tile::<6, P>(k, xs, ws, &mut acc),
                5 => tile::<5, P>(k, xs, ws, &mut acc),
                4 => tile::<4, P>(k, xs, ws, &mut acc),
                3 => tile::<3, P>(k, xs, ws, &mut acc),
                2 => tile::<2, P>(k, xs, ws, &mut acc),
                _ => tile::<1, P>(k, xs, ws, &mut acc),
            }
            for (i, a) in acc.iter().take(rows).enumerate() {
                let off = (r + i) * ldc + jp - j0;
                for (o, v) in c[off..off + width].iter_mut().zip(a.as_flattened()) {
                    *o += v;
                }
            }
            r += rows;
        }
    }

    /// `acc[i][q][j] = Σ_kk xs[i·k + kk] · ws[q·k + kk][j]` for `R` rows over `P` panels.
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn tile<const R: usize, const P: usize>(
        k: usize,
        xs: &[f32],
        ws: &[[f32; NR]],
        acc: &mut [[[f32; NR]; P]; MR],
    ) {
        assert!(xs.len() >= R * k && ws.len() >= P * k);
        let mut a: [[__m512; P]; R] = [[_mm512_setzero_ps(); P]; R];
        for kk in 0..k {
            let mut w: [__m512; P] = [_mm512_setzero_ps(); P];
            for (q, wq) in w.iter_mut().enumerate() {
                // SAFETY: a `&[f32; NR]` is NR readable floats, one zmm vector.
                *wq = unsafe { _mm512_loadu_ps(ws[q * k + kk].as_ptr()) };
            }
            for (i, ai) in a.iter_mut().enumerate() {
                let xv = _mm512_set1_ps(xs[i * k + kk]);
                for (aiq, wq) in ai.iter_mut().zip(&w) {
                    *aiq = _mm512_fmadd_ps(xv, *wq, *aiq);
                }
            }
        }
        for (dst, src) in acc.iter_mut().zip(&a) {
            for (d, s) in dst.iter_mut().zip(src) {
                // SAFETY: a `&mut [f32; NR]` is NR writable floats, one zmm vector.
                unsafe { _mm512_storeu_ps(d.as_mut_ptr(), *s) };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::{Op, matmul};
    use crate::testutil::{assert_close, rand_vec};

    /// Every output of either kernel is one chain of fused multiply-adds over k in order,
    /// from zero, then added to C: the same bits as a scalar loop, whichever kernel the CPU
    /// runs (so the plans are the same on an AVX2 and an AVX-512 machine), and close to gemm.
    #[test]
    fn packed_products_equal_one_fused_chain_bit_for_bit_for_every_row_count_and_ragged_widths() {
        for (m, k, n) in [
            (1, 1, 1),
            (13, 5, 100),
            (173, 291, 256),
            (2, 3, 70),
            (6, 291, 1024),
            (7, 37, 21),
            (13, 5, 16),
            (86, 547, 256),
            (4, 300, 33),
            (2, 64, 40),
            (3, 17, 80),
            (1, 291, 1024),
            (0, 8, 8),
        ] {
            let x = rand_vec(m * k, 1.0, 1);
            let w = rand_vec(k * n, 1.0, 2);
            let c0 = rand_vec(m * n, 1.0, 3);
            let mut gemm = c0.clone();
            matmul(m, n, k, &x, Op::N, &w, Op::N, &mut gemm, true);
            let mut want = c0.clone();
            for i in 0..m {
                for j in 0..n {
                    let s = (0..k).fold(0f32, |s, kk| x[i * k + kk].mul_add(w[kk * n + j], s));
                    want[i * n + j] += s;
                }
            }
            assert_close(&format!("{m}×{k}×{n} chain"), &want, &gemm, 1e-4);
            let b = Packed::from_kn(&w, k, n);
            let mut got = c0.clone();
            matmul_packed(m, &x, &b, &mut got);
            assert_eq!(got, want, "{m}×{k}×{n}, dispatched");
            let mut portable = c0.clone();
            panels_portable(m, &x, &b, 0, b.panel_count(), &mut portable, n, 0);
            assert_eq!(portable, want, "{m}×{k}×{n}, portable");
            // The same product with the weights stored transposed, [n, k].
            let wt: Vec<f32> = (0..n * k).map(|i| w[(i % k) * n + i / k]).collect();
            for parts in [1, 2, 3] {
                let mut got = c0.clone();
                matmul_packed_par(m, &x, &Packed::from_nk(&wt, n, k), &mut got, parts);
                assert_eq!(got, want, "{m}×{k}×{n} in {parts}");
            }
        }
    }
}
