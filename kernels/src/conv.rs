//! Batched im2col / col2im on the channel-major layout `[C, N, H, W]` ("CNHW").
//!
//! With the batch inside the column index, a convolution over `n` images is one matrix product
//! `W[C_out, C_in·k·k] · cols[C_in·k·k, n·Ho·Wo]` whose result is already the CNHW output, and
//! its two gradients are two more products (`dW = dOut · colsᵀ`, `dCols = Wᵀ · dOut`, then
//! col2im). A transposed convolution is the adjoint: `cols = Wᵀ · X`, then col2im into the
//! larger image; its gradients use im2col of the output gradient. Both use the same
//! [`Geom`]: the geometry of the convolution seen from the larger (input of a conv, output of
//! a transposed conv) image.

/// Geometry of a square-kernel convolution over `c` channels of `h × w` images with kernel
/// `k`, stride `s`, zero padding `p`, giving `ho × wo` outputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Geom {
    /// Channels.
    pub c: usize,
    /// Image height.
    pub h: usize,
    /// Image width.
    pub w: usize,
    /// Kernel side.
    pub k: usize,
    /// Stride.
    pub s: usize,
    /// Zero padding on each side.
    pub p: usize,
    /// Output height.
    pub ho: usize,
    /// Output width.
    pub wo: usize,
}

impl Geom {
    /// The convolution geometry, or `None` when the kernel does not fit or the stride is 0.
    pub fn new(c: usize, h: usize, w: usize, k: usize, s: usize, p: usize) -> Option<Geom> {
        if s == 0 || k == 0 {
            return None;
        }
        let ho = (h + 2 * p).checked_sub(k)? / s + 1;
        let wo = (w + 2 * p).checked_sub(k)? / s + 1;
        Some(Geom {
            c,
            h,
            w,
            k,
            s,
            p,
            ho,
            wo,
        })
    }

    /// Rows of the column matrix: `c · k · k`.
    pub fn rows(&self) -> usize {
        self.c * self.k * self.k
    }

    /// Output positions per image: `ho · wo`.
    pub fn out_positions(&self) -> usize {
        self.ho * self.wo
    }

    /// Input positions per image: `h · w`.
    pub fn in_positions(&self) -> usize {
        self.h * self.w
    }

    /// Calls `f(col_row_start, image_row_start, span)` for every (channel, kernel offset,
    /// image, output row): the shared walk of im2col and col2im. `col_row_start` indexes the
    /// column matrix, `image_row_start` the image row read (None when it falls in the
    /// padding), `span` = [`Geom::valid_span`] of the kernel column, computed once per offset.
    #[inline(always)]
    fn walk(&self, n: usize, mut f: impl FnMut(usize, Option<usize>, (usize, usize, usize))) {
        let (k, s, p) = (self.k, self.s, self.p);
        let pout = self.out_positions();
        let ncols = n * pout;
        for c in 0..self.c {
            for ki in 0..k {
                for kj in 0..k {
                    let span = self.valid_span(kj);
                    let row0 = ((c * k + ki) * k + kj) * ncols;
                    for b in 0..n {
                        let plane0 = (c * n + b) * self.h * self.w;
                        for oy in 0..self.ho {
                            let iy = (oy * s + ki).checked_sub(p).filter(|&v| v < self.h);
                            f(
                                row0 + b * pout + oy * self.wo,
                                iy.map(|y| plane0 + y * self.w),
                                span,
                            );
                        }
                    }
                }
            }
        }
    }

    /// Column index range of output row `ox ∈ [0, wo)` that reads a real pixel for horizontal
    /// kernel offset `kj` (the rest read padding), and the first input column read.
    #[inline]
    fn valid_span(&self, kj: usize) -> (usize, usize, usize) {
        // ix = ox·s + kj − p ∈ [0, w)
        let lo = if kj >= self.p {
            0
        } else {
            (self.p - kj).div_ceil(self.s)
        };
        let hi = if self.w + self.p > kj {
            ((self.w + self.p - kj - 1) / self.s + 1).min(self.wo)
        } else {
            0
        };
        let lo = lo.min(self.wo);
        let hi = hi.max(lo);
        let ix0 = (lo * self.s + kj).saturating_sub(self.p);
        (lo, hi, ix0)
    }
}

/// `cols[c·k·k, n·ho·wo] = im2col(x[c, n, h, w])` (overwrites `cols`).
///
/// # Panics
/// If a slice is shorter than the geometry needs (a programming error).
pub fn im2col(g: &Geom, n: usize, x: &[f32], cols: &mut [f32]) {
    assert!(x.len() >= g.c * n * g.in_positions(), "im2col: short input");
    assert!(
        cols.len() >= g.rows() * n * g.out_positions(),
        "im2col: short cols"
    );
    let (wo, s, w) = (g.wo, g.s, g.w);
    g.walk(n, |dst0, src_row, (lo, hi, ix0)| {
        let dst = &mut cols[dst0..dst0 + wo];
        let Some(src0) = src_row else {
            dst.fill(0.0);
            return;
        };
        dst[..lo].fill(0.0);
        dst[hi..].fill(0.0);
        let m = hi - lo;
        if m == 0 {
            return;
        }
        let src = &x[src0 + ix0..src0 + w];
        let dst = &mut dst[lo..hi];
        match s {
            1 => dst.copy_from_slice(&src[..m]),
            2 if src.len() >= 2 * m => {
                for (d, pair) in dst.iter_mut().zip(src.chunks_exact(2)) {
                    *d = pair[0];
                }
            }
            _ => {
                for (d, &v) in dst.iter_mut().zip(src.iter().step_by(s)) {
                    *d = v;
                }
            }
        }
    });
}

/// `rows[ho·wo, k·k·c] = im2row(x[h, w, c])` for one image stored channel-last ("HWC"): row
/// `oy·wo + ox` is the patch under output position (oy, ox), its values in (ki, kj, c) order,
/// zeros where the kernel covers padding (overwrites `rows`). The transpose of [`im2col`] up
/// to that reordering of a row: with the weight permuted to `[c_out, k, k, c]`, a convolution
/// is `rows · Wᵀ`, whose result is the HWC output. In HWC the `k·c` values of one kernel row
/// lie side by side, so a patch is `k` copies.
///
/// # Panics
/// If a slice is shorter than the geometry needs (a programming error).
pub fn im2row_hwc(g: &Geom, x: &[f32], rows: &mut [f32]) {
    im2row_hwc_range(g, x, 0..g.out_positions(), rows);
}

/// The rows of output positions `positions` of [`im2row_hwc`] (row `i` of `rows` is position
/// `positions.start + i`): one core's share of a convolution split by positions.
///
/// # Panics
/// If a slice is shorter than the geometry needs, or the range ends past the positions.
pub fn im2row_hwc_range(g: &Geom, x: &[f32], positions: std::ops::Range<usize>, rows: &mut [f32]) {
    assert!(x.len() >= g.c * g.in_positions(), "im2row: short input");
    assert!(
        positions.end <= g.out_positions(),
        "im2row: positions past the end"
    );
    let width = g.rows();
    assert!(rows.len() >= width * positions.len(), "im2row: short rows");
    let (c, k, s, p) = (g.c, g.k, g.s, g.p);
    let run = k * c;
    let first = positions.start;
    for pos in positions {
        let (oy, ox) = (pos / g.wo, pos % g.wo);
        let row = &mut rows[(pos - first) * width..(pos - first + 1) * width];
        // Input columns ox·s − p … ox·s − p + k − 1; all inside unless near a padded edge.
        let x0 = (ox * s).checked_sub(p).filter(|&v| v + k <= g.w);
        for (ki, dst) in row.chunks_exact_mut(run).enumerate() {
            let Some(iy) = (oy * s + ki).checked_sub(p).filter(|&v| v < g.h) else {
                dst.fill(0.0);
                continue;
            };
            let line = iy * g.w;
            match x0 {
                Some(x0) => dst.copy_from_slice(&x[(line + x0) * c..(line + x0 + k) * c]),
                None => {
                    for (kj, px) in dst.chunks_exact_mut(c).enumerate() {
                        match (ox * s + kj).checked_sub(p).filter(|&v| v < g.w) {
                            Some(ix) => {
                                px.copy_from_slice(&x[(line + ix) * c..(line + ix + 1) * c]);
                            }
                            None => px.fill(0.0),
                        }
                    }
                }
            }
        }
    }
}

/// `x[c, n, h, w] += col2im(cols[c·k·k, n·ho·wo])`: the adjoint of [`im2col`] (accumulates;
/// zero `x` first for a plain result).
///
/// # Panics
/// If a slice is shorter than the geometry needs (a programming error).
pub fn col2im(g: &Geom, n: usize, cols: &[f32], x: &mut [f32]) {
    assert!(x.len() >= g.c * n * g.in_positions(), "col2im: short image");
    assert!(
        cols.len() >= g.rows() * n * g.out_positions(),
        "col2im: short cols"
    );
    let (s, w) = (g.s, g.w);
    g.walk(n, |src0, dst_row, (lo, hi, ix0)| {
        let Some(dst0) = dst_row else {
            return;
        };
        let m = hi - lo;
        if m == 0 {
            return;
        }
        let src = &cols[src0 + lo..src0 + hi];
        let dst = &mut x[dst0 + ix0..dst0 + w];
        match s {
            1 => {
                for (d, &v) in dst[..m].iter_mut().zip(src) {
                    *d += v;
                }
            }
            2 if dst.len() >= 2 * m => {
                for (pair, &v) in dst.chunks_exact_mut(2).zip(src) {
                    pair[0] += v;
                }
            }
            _ => {
                for (d, &v) in dst.iter_mut().step_by(s).zip(src) {
                    *d += v;
                }
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{assert_close, rand_vec};

    fn naive_im2col(g: &Geom, n: usize, x: &[f32]) -> Vec<f32> {
        let pout = g.out_positions();
        let mut cols = vec![0f32; g.rows() * n * pout];
        for c in 0..g.c {
            for ki in 0..g.k {
                for kj in 0..g.k {
                    for b in 0..n {
                        for oy in 0..g.ho {
                            for ox in 0..g.wo {
                                let iy = (oy * g.s + ki) as isize - g.p as isize;
                                let ix = (ox * g.s + kj) as isize - g.p as isize;
                                let v = if iy >= 0
                                    && ix >= 0
                                    && (iy as usize) < g.h
                                    && (ix as usize) < g.w
                                {
                                    x[((c * n + b) * g.h + iy as usize) * g.w + ix as usize]
                                } else {
                                    0.0
                                };
                                cols[((c * g.k + ki) * g.k + kj) * n * pout
                                    + b * pout
                                    + oy * g.wo
                                    + ox] = v;
                            }
                        }
                    }
                }
            }
        }
        cols
    }

    /// (h, w, k, s, p): strides 1–3, padding 0–3, kernels wider than the image.
    const GEOMETRIES: [(usize, usize, usize, usize, usize); 9] = [
        (9, 9, 3, 1, 0),
        (9, 7, 4, 2, 0),
        (8, 8, 3, 2, 1),
        (6, 6, 5, 1, 2),
        (11, 11, 5, 2, 0),
        (5, 5, 4, 3, 2),
        (1, 1, 5, 1, 2),
        (2, 2, 7, 1, 3),
        (3, 1, 3, 2, 1),
    ];

    #[test]
    fn im2col_matches_the_definition_and_col2im_is_its_adjoint() {
        for (h, w, k, s, p) in GEOMETRIES {
            let g = Geom::new(2, h, w, k, s, p).expect("geometry");
            let n = 3;
            let x = rand_vec(g.c * n * h * w, 1.0, 7);
            let mut cols = vec![f32::NAN; g.rows() * n * g.out_positions()];
            im2col(&g, n, &x, &mut cols);
            assert_close(
                &format!("im2col {g:?}"),
                &cols,
                &naive_im2col(&g, n, &x),
                0.0,
            );
            // <im2col(x), y> == <x, col2im(y)>
            let y = rand_vec(cols.len(), 1.0, 8);
            let mut back = vec![0f32; x.len()];
            col2im(&g, n, &y, &mut back);
            let lhs: f64 = cols.iter().zip(&y).map(|(a, b)| (a * b) as f64).sum();
            let rhs: f64 = x.iter().zip(&back).map(|(a, b)| (a * b) as f64).sum();
            assert!(
                (lhs - rhs).abs() < 1e-3 * lhs.abs().max(1.0),
                "{g:?}: {lhs} vs {rhs}"
            );
        }
    }

    #[test]
    fn im2row_of_the_channel_last_image_is_im2col_transposed_and_reordered() {
        for (h, w, k, s, p) in GEOMETRIES {
            let c = 3;
            let g = Geom::new(c, h, w, k, s, p).expect("geometry");
            let x = rand_vec(c * h * w, 1.0, 9);
            let cols = naive_im2col(&g, 1, &x);
            let hwc: Vec<f32> = (0..h * w * c).map(|i| x[(i % c) * h * w + i / c]).collect();
            let mut rows = vec![f32::NAN; g.rows() * g.out_positions()];
            im2row_hwc(&g, &hwc, &mut rows);
            let pout = g.out_positions();
            let want: Vec<f32> = (0..rows.len())
                .map(|i| {
                    let (pos, r) = (i / g.rows(), i % g.rows());
                    let (ki, kj, ch) = (r / (k * c), r / c % k, r % c);
                    cols[((ch * k + ki) * k + kj) * pout + pos]
                })
                .collect();
            assert_close(&format!("im2row {g:?}"), &rows, &want, 0.0);
            // Any split of the positions gives the same rows.
            let mid = g.out_positions() / 3;
            let mut halves = vec![f32::NAN; rows.len()];
            let (a, b) = halves.split_at_mut(mid * g.rows());
            im2row_hwc_range(&g, &hwc, 0..mid, a);
            im2row_hwc_range(&g, &hwc, mid..g.out_positions(), b);
            assert_close(&format!("im2row split {g:?}"), &halves, &rows, 0.0);
        }
    }

    #[test]
    fn impossible_geometry_is_none() {
        assert_eq!(Geom::new(1, 3, 3, 5, 1, 0), None);
        assert_eq!(Geom::new(1, 3, 3, 3, 0, 0), None);
        assert!(Geom::new(1, 3, 3, 5, 1, 1).is_some());
    }
}
