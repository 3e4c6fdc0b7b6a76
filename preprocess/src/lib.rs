//! Car Racing frame preprocessing, one implementation for every crate that feeds frames to the
//! world model: the simulator (its observations), the world model (recorded frames of another
//! size) and the ROS 2 bridge (camera frames).
//!
//! [`car_racing`] is the paper's `utils.process_frame`: rows 0..84 of a 96×96 rgb8 frame (the
//! indicator bar cut off), the width resized 96 → 84 with Pillow's Lanczos, exact black → white.
//! [`resize`] is Pillow's `Image.resize(size, Image.LANCZOS)` for any sizes (horizontal pass,
//! then vertical, 8-bit in between, as Pillow does), byte for byte. [`to_model_input`] is the
//! rule the world model applies to a frame of any size. [`LanczosH`] holds the horizontal
//! coefficients and the fast path used per frame by the simulator. Pure: no I/O, no allocation
//! on the simulator's path.

/// Width and height of a raw Car Racing frame (with the indicator bar).
pub const CR_RAW_PX: usize = 96;
/// Width and height of a preprocessed Car Racing frame.
pub const CR_OBS_PX: usize = 84;

/// A frame that does not have the bytes its size says, or a size of zero.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PreprocessError {
    /// The buffer length is not `width · height · 3`.
    #[error("an rgb8 frame of {width}×{height} has {expected} bytes, got {actual}")]
    Length {
        /// Frame width in pixels.
        width: usize,
        /// Frame height in pixels.
        height: usize,
        /// `width · height · 3`.
        expected: usize,
        /// The buffer's length.
        actual: usize,
    },
    /// A width or height of zero (input or output).
    #[error("cannot resize {from_w}×{from_h} to {to_w}×{to_h}: sizes must be at least 1")]
    Empty {
        /// Input width.
        from_w: usize,
        /// Input height.
        from_h: usize,
        /// Output width.
        to_w: usize,
        /// Output height.
        to_h: usize,
    },
}

fn check_len(rgb: &[u8], width: usize, height: usize) -> Result<(), PreprocessError> {
    let expected = width * height * 3;
    if rgb.len() != expected {
        return Err(PreprocessError::Length {
            width,
            height,
            expected,
            actual: rgb.len(),
        });
    }
    Ok(())
}

/// PIL's fixed-point precision for 8-bit resampling.
const PRECISION_BITS: u32 = 32 - 8 - 2;

/// Horizontal Lanczos coefficients exactly as PIL's `precompute_coeffs` +
/// `normalize_coeffs_8bpc` (support 3, scaled by the down-sampling factor).
///
/// [`LanczosH::apply`] is PIL's loop. [`LanczosH::apply_fast`] gives the same bytes faster on
/// rendered frames, which are runs of one colour: per row the runs are found once (branch-free),
/// outputs whose tap window lies inside one run take its colour (the normalised weights map a
/// flat colour to itself — checked for every output pixel and value at construction), windows
/// over exactly two runs take two multiplies per channel (prefix sums of the weights), the others
/// a fixed 8-tap dot product, and a row equal to the one above reuses its output. Integer
/// sums do not depend on the order, so the bytes are PIL's (tested on noise and blocky rows).
#[derive(Debug, Clone)]
pub struct LanczosH {
    in_w: usize,
    out_w: usize,
    ksize: usize,
    bounds: Vec<(usize, usize)>,
    kk: Vec<i32>,
    /// True when, for every output pixel, a window of one colour maps to that colour exactly
    /// (`clip8(half + v·Σk) == v` for every v), so flat windows are copied.
    all_identity: bool,
    /// Per output pixel: an 8-pixel window start and its weights, zero-padded (when every
    /// window has at most 8 taps, as 96 → 84 has at most 7), for a fixed-length dot product.
    fixed8: Option<Vec<(usize, [i32; 8])>>,
    /// Per output pixel, `ksize + 1` prefix sums of its weights (`prefix[0] = 0`): a window over
    /// exactly two runs is `c₁·P[split] + c₂·(P[n] − P[split])`.
    prefix: Vec<i32>,
    /// `first_from[s]`: the first output pixel whose window starts at or after input pixel s.
    first_from: Vec<usize>,
    /// `end_until[e]`: one past the last output pixel whose window ends at or before pixel e.
    end_until: Vec<usize>,
}

impl LanczosH {
    /// Coefficients for resizing a width `in_w` to `out_w`.
    pub fn new(in_w: usize, out_w: usize) -> Self {
        fn sinc(x: f64) -> f64 {
            if x == 0.0 {
                1.0
            } else {
                let x = x * std::f64::consts::PI;
                x.sin() / x
            }
        }
        fn lanczos(x: f64) -> f64 {
            if (-3.0..3.0).contains(&x) {
                sinc(x) * sinc(x / 3.0)
            } else {
                0.0
            }
        }
        let scale = in_w as f64 / out_w as f64;
        let filterscale = scale.max(1.0);
        let support = 3.0 * filterscale;
        let ksize = support.ceil() as usize * 2 + 1;
        let mut bounds = Vec::with_capacity(out_w);
        let mut kk = vec![0i32; out_w * ksize];
        for xx in 0..out_w {
            let center = (xx as f64 + 0.5) * scale;
            let ss = 1.0 / filterscale;
            let xmin = ((center - support + 0.5) as i64).max(0) as usize;
            let xmax = ((center + support + 0.5) as i64).min(in_w as i64) as usize - xmin;
            let mut k = vec![0.0f64; ksize];
            let mut ww = 0.0;
            for (x, kx) in k.iter_mut().enumerate().take(xmax) {
                let w = lanczos((x as f64 + xmin as f64 - center + 0.5) * ss);
                *kx = w;
                ww += w;
            }
            for (x, kv) in k.iter().enumerate().take(xmax) {
                let v = if ww != 0.0 { kv / ww } else { *kv };
                let f = v * (1u32 << PRECISION_BITS) as f64;
                kk[xx * ksize + x] = if v < 0.0 {
                    (-0.5 + f) as i32
                } else {
                    (0.5 + f) as i32
                };
            }
            bounds.push((xmin, xmax));
        }
        let mut prefix = vec![0i32; out_w * (ksize + 1)];
        for xx in 0..out_w {
            for t in 0..ksize {
                prefix[xx * (ksize + 1) + t + 1] =
                    prefix[xx * (ksize + 1) + t] + kk[xx * ksize + t];
            }
        }
        let half = 1i32 << (PRECISION_BITS - 1);
        let all_identity = (0..out_w).all(|xx| {
            let ksum = prefix[xx * (ksize + 1) + bounds[xx].1];
            bounds[xx].1 > 0 && (0..=255i32).all(|v| clip8(half + v * ksum) as i32 == v)
        });
        let first_from = (0..=in_w)
            .map(|s| bounds.partition_point(|&(xmin, _)| xmin < s))
            .collect();
        let end_until = (0..=in_w)
            .map(|e| bounds.partition_point(|&(xmin, n)| xmin + n <= e))
            .collect();
        let fixed8 = (in_w >= 8 && bounds.iter().all(|&(_, n)| n <= 8)).then(|| {
            bounds
                .iter()
                .enumerate()
                .map(|(xx, &(xmin, n))| {
                    let start = xmin.min(in_w - 8);
                    let mut k = [0i32; 8];
                    let shift = xmin - start;
                    k[shift..shift + n].copy_from_slice(&kk[xx * ksize..xx * ksize + n]);
                    (start, k)
                })
                .collect()
        });
        LanczosH {
            in_w,
            out_w,
            ksize,
            bounds,
            kk,
            fixed8,
            prefix,
            all_identity,
            first_from,
            end_until,
        }
    }

    /// Resizes the first `rows` rows (same contract and bytes as [`LanczosH::apply`]): per row
    /// the colour runs are found once; outputs whose window lies inside one run are filled with
    /// its colour in bulk, the others cost one multiply per run and channel instead of one per tap.
    pub fn apply_fast(&self, src: &[u8], rows: usize, out: &mut [u8]) {
        self.apply_fast_mapped(src, rows, out, false);
    }

    /// [`LanczosH::apply_fast`], then exact black → white when `black_to_white` (the Car Racing
    /// pre-processing), done where the output pixels are written instead of in a second pass.
    pub fn apply_fast_mapped(&self, src: &[u8], rows: usize, out: &mut [u8], black_to_white: bool) {
        let (true, Some(fixed8)) = (self.all_identity, self.fixed8.as_ref()) else {
            self.apply(src, rows, out);
            if black_to_white {
                for px in out.chunks_exact_mut(3).take(rows * self.out_w) {
                    if px == [0, 0, 0] {
                        px.copy_from_slice(&[255, 255, 255]);
                    }
                }
            }
            return;
        };
        let map = |c: [u8; 3]| {
            if black_to_white && c == [0, 0, 0] {
                [255, 255, 255]
            } else {
                c
            }
        };
        let half = 1i32 << (PRECISION_BITS - 1);
        let (w, ow) = (self.in_w, self.out_w);
        let mut starts_buf = vec![0usize; w + 1];
        let mut cols_buf = vec![[0u8; 3]; w + 1];
        let mut prev_row: Option<&[u8]> = None;
        for (y, row) in src.chunks_exact(w * 3).enumerate().take(rows) {
            // A row equal to the one above (common: the road runs up the frame) resizes to the
            // same output row.
            if prev_row == Some(row) && y > 0 {
                let (done, rest) = out.split_at_mut(y * ow * 3);
                if let Some(dst) = rest.get_mut(..ow * 3) {
                    dst.copy_from_slice(&done[(y - 1) * ow * 3..]);
                }
                continue;
            }
            prev_row = Some(row);
            let Some(out_row) = out.get_mut(y * ow * 3..(y + 1) * ow * 3) else {
                break;
            };
            // Run starts: pixel 0 and every pixel that differs from its left neighbour.
            // Rows are long runs, so the row is compared with itself shifted by one pixel,
            // 8 bytes at a time, and only a differing word is looked at closely.
            let bytes = w * 3;
            starts_buf[0] = 0;
            cols_buf[0] = [row[0], row[1], row[2]];
            let mut n_runs = 1usize;
            let mut i = 3usize;
            while i + 8 <= bytes {
                let (Ok(a), Ok(b)) = (
                    <[u8; 8]>::try_from(&row[i..i + 8]),
                    <[u8; 8]>::try_from(&row[i - 3..i + 5]),
                ) else {
                    break;
                };
                let diff = u64::from_le_bytes(a) ^ u64::from_le_bytes(b);
                if diff == 0 {
                    i += 8;
                    continue;
                }
                let x = (i + (diff.trailing_zeros() / 8) as usize) / 3;
                starts_buf[n_runs] = x;
                cols_buf[n_runs] = [row[x * 3], row[x * 3 + 1], row[x * 3 + 2]];
                n_runs += 1;
                i = (x + 1) * 3;
            }
            // The tail, pixel by pixel (bytes before `i` are known equal to their left pixel's).
            for x in (i / 3).max(1)..w {
                if row[x * 3..x * 3 + 3] != row[x * 3 - 3..x * 3] {
                    starts_buf[n_runs] = x;
                    cols_buf[n_runs] = [row[x * 3], row[x * 3 + 1], row[x * 3 + 2]];
                    n_runs += 1;
                }
            }
            starts_buf[n_runs] = w;
            let starts = &starts_buf[..=n_runs];
            let cols = &cols_buf[..n_runs];
            // A window with more than one colour: the fixed 8-tap dot product (constant trip
            // count, no data-dependent branches).
            let general = |xx: usize, o: &mut [u8]| {
                let (start, k) = &fixed8[xx];
                let Some(taps) = row.get(start * 3..start * 3 + 24) else {
                    return;
                };
                let (mut s0, mut s1, mut s2) = (half, half, half);
                for t in 0..8 {
                    s0 += taps[t * 3] as i32 * k[t];
                    s1 += taps[t * 3 + 1] as i32 * k[t];
                    s2 += taps[t * 3 + 2] as i32 * k[t];
                }
                o.copy_from_slice(&map([clip8(s0), clip8(s1), clip8(s2)]));
            };
            let ks = self.ksize + 1;
            let mut xx = 0usize;
            // The last run that had outputs of its own colour.
            let mut last_flat: Option<usize> = None;
            for r in 0..cols.len() {
                let (fa, fb) = (self.first_from[starts[r]], self.end_until[starts[r + 1]]);
                if fa >= fb {
                    continue;
                }
                let fa = fa.max(xx);
                if r > 0 && last_flat == Some(r - 1) {
                    // Between the flat outputs of two adjacent runs every window covers exactly
                    // those two runs (window starts and ends grow with the output index).
                    let (c1, c2) = (cols[r - 1], cols[r]);
                    let split = starts[r];
                    for j in xx..fa {
                        let (xmin, n) = self.bounds[j];
                        let p = &self.prefix[j * ks..j * ks + n + 1];
                        let k1 = p[split.clamp(xmin, xmin + n) - xmin];
                        let k2 = p[n] - k1;
                        let px = std::array::from_fn(|c| {
                            clip8(half + c1[c] as i32 * k1 + c2[c] as i32 * k2)
                        });
                        out_row[j * 3..j * 3 + 3].copy_from_slice(&map(px));
                    }
                } else {
                    for j in xx..fa {
                        general(j, &mut out_row[j * 3..j * 3 + 3]);
                    }
                }
                last_flat = Some(r);
                let c = map(cols[r]);
                for o in out_row[fa * 3..fb * 3].chunks_exact_mut(3) {
                    o.copy_from_slice(&c);
                }
                xx = xx.max(fb);
            }
            for j in xx..ow {
                general(j, &mut out_row[j * 3..j * 3 + 3]);
            }
        }
    }

    /// Resizes the first `rows` rows of an rgb8 image of width `in_w` into `out` (width `out_w`).
    pub fn apply(&self, src: &[u8], rows: usize, out: &mut [u8]) {
        let half = 1i32 << (PRECISION_BITS - 1);
        for (row, out_row) in src
            .chunks_exact(self.in_w * 3)
            .zip(out.chunks_exact_mut(self.out_w * 3))
            .take(rows)
        {
            for (xx, o) in out_row.chunks_exact_mut(3).enumerate() {
                let (xmin, xmax) = self.bounds[xx];
                let k = &self.kk[xx * self.ksize..xx * self.ksize + xmax];
                let taps = &row[xmin * 3..(xmin + xmax) * 3];
                let (mut s0, mut s1, mut s2) = (half, half, half);
                for (p, &kv) in taps.chunks_exact(3).zip(k) {
                    s0 += p[0] as i32 * kv;
                    s1 += p[1] as i32 * kv;
                    s2 += p[2] as i32 * kv;
                }
                o[0] = clip8(s0);
                o[1] = clip8(s1);
                o[2] = clip8(s2);
            }
        }
    }
}

fn clip8(v: i32) -> u8 {
    if v >= (1 << PRECISION_BITS << 8) {
        255
    } else if v <= 0 {
        0
    } else {
        (v >> PRECISION_BITS) as u8
    }
}

impl LanczosH {
    /// Resizes the height of an rgb8 image of width `width` and height `in_w` (this table's
    /// input size) to `out_w` rows: Pillow's vertical pass (`ImagingResampleVertical_8bpc`),
    /// the same coefficients applied down the columns.
    fn apply_vertical(&self, src: &[u8], width: usize, out: &mut [u8]) {
        let half = 1i32 << (PRECISION_BITS - 1);
        let stride = width * 3;
        for (yy, out_row) in out.chunks_exact_mut(stride).enumerate().take(self.out_w) {
            let (ymin, ymax) = self.bounds[yy];
            let k = &self.kk[yy * self.ksize..yy * self.ksize + ymax];
            for (i, o) in out_row.iter_mut().enumerate() {
                let mut s = half;
                for (t, &kv) in k.iter().enumerate() {
                    s += src[(ymin + t) * stride + i] as i32 * kv;
                }
                *o = clip8(s);
            }
        }
    }
}

/// The paper's Car Racing preprocessing into `out` (84·84·3 bytes) with a 96 → 84 table:
/// rows 0..84 of the 96×96 frame `rgb96`, width resized with Pillow's Lanczos, exact black →
/// white. The simulator's per-frame path (no allocation); see [`car_racing`] for checked input.
pub fn car_racing_into(rgb96: &[u8], lanczos: &LanczosH, out: &mut [u8]) {
    lanczos.apply_fast_mapped(rgb96, CR_OBS_PX, out, true);
}

/// The paper's Car Racing preprocessing of a raw 96×96 rgb8 frame: an 84×84 rgb8 frame.
pub fn car_racing(rgb96: &[u8]) -> Result<Vec<u8>, PreprocessError> {
    check_len(rgb96, CR_RAW_PX, CR_RAW_PX)?;
    let mut out = vec![0u8; CR_OBS_PX * CR_OBS_PX * 3];
    car_racing_into(rgb96, &LanczosH::new(CR_RAW_PX, CR_OBS_PX), &mut out);
    Ok(out)
}

/// Pillow's `Image.resize((out_w, out_h), Image.LANCZOS)` of an rgb8 image, byte for byte:
/// the horizontal pass first when the width changes, then the vertical pass when the height
/// changes (each skipped when its size stays, as Pillow skips it).
pub fn resize(
    rgb: &[u8],
    width: usize,
    height: usize,
    out_w: usize,
    out_h: usize,
) -> Result<Vec<u8>, PreprocessError> {
    if width == 0 || height == 0 || out_w == 0 || out_h == 0 {
        return Err(PreprocessError::Empty {
            from_w: width,
            from_h: height,
            to_w: out_w,
            to_h: out_h,
        });
    }
    check_len(rgb, width, height)?;
    let horizontal = if out_w != width {
        let mut tmp = vec![0u8; out_w * height * 3];
        LanczosH::new(width, out_w).apply_fast(rgb, height, &mut tmp);
        tmp
    } else {
        rgb.to_vec()
    };
    if out_h == height {
        return Ok(horizontal);
    }
    let mut out = vec![0u8; out_w * out_h * 3];
    LanczosH::new(height, out_h).apply_vertical(&horizontal, out_w, &mut out);
    Ok(out)
}

/// A frame of any size made the world model's `size`×`size` input (rgb8, HWC):
/// already `size`² → unchanged; a raw Car Racing frame (96×96) → [`car_racing`], then
/// [`resize`]d when `size` is not 84; any other size → [`resize`]d (Lanczos, no crop).
pub fn to_model_input(
    rgb: &[u8],
    width: usize,
    height: usize,
    size: usize,
) -> Result<Vec<u8>, PreprocessError> {
    check_len(rgb, width, height)?;
    if width == size && height == size {
        return Ok(rgb.to_vec());
    }
    if width == CR_RAW_PX && height == CR_RAW_PX {
        let cr = car_racing(rgb)?;
        if size == CR_OBS_PX {
            return Ok(cr);
        }
        return resize(&cr, CR_OBS_PX, CR_OBS_PX, size, size);
    }
    resize(rgb, width, height, size, size)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Expected bytes from Pillow 13 (`Image.resize((84, 2), Image.LANCZOS)` of the same rows).
    const PIL_84: &[u8] = &[
        100, 3, 0, 100, 45, 1, 100, 88, 6, 100, 130, 12, 100, 169, 21, 100, 227, 33, 100, 28, 48,
        100, 34, 65, 100, 86, 85, 100, 128, 107, 100, 164, 132, 100, 234, 160, 100, 56, 192, 100,
        25, 219, 100, 85, 7, 100, 125, 38, 100, 161, 81, 100, 236, 124, 100, 88, 167, 100, 17, 231,
        100, 85, 42, 100, 123, 59, 100, 159, 119, 100, 233, 208, 100, 122, 116, 100, 10, 27, 100,
        84, 127, 100, 120, 184, 100, 158, 9, 100, 226, 71, 100, 155, 182, 100, 7, 108, 100, 82, 37,
        100, 118, 156, 100, 158, 231, 100, 218, 70, 100, 187, 182, 100, 9, 167, 100, 79, 68, 100,
        115, 230, 99, 157, 108, 102, 209, 135, 198, 215, 9, 201, 16, 138, 200, 74, 141, 200, 114,
        60, 200, 155, 240, 200, 200, 136, 200, 236, 179, 200, 31, 94, 200, 67, 136, 200, 112, 81,
        200, 154, 84, 200, 193, 90, 200, 251, 43, 200, 52, 98, 200, 58, 31, 200, 110, 92, 200, 152,
        55, 200, 188, 76, 200, 255, 100, 200, 80, 71, 200, 49, 144, 200, 109, 97, 200, 149, 175,
        200, 185, 150, 200, 255, 229, 200, 112, 49, 200, 41, 161, 200, 109, 111, 200, 147, 23, 200,
        183, 132, 200, 255, 124, 200, 146, 221, 200, 34, 59, 200, 108, 190, 200, 142, 158, 200,
        202, 84, 200, 171, 236, 200, 0, 141, 200, 63, 26, 200, 99, 135, 200, 142, 167, 200, 184,
        65, 0, 226, 10, 8, 0, 10, 17, 10, 10, 25, 0, 10, 32, 186, 10, 40, 79, 10, 48, 0, 10, 57, 0,
        10, 65, 79, 10, 73, 186, 10, 81, 0, 10, 88, 10, 10, 96, 0, 10, 104, 223, 10, 113, 13, 10,
        121, 3, 10, 129, 0, 10, 137, 154, 10, 144, 117, 10, 152, 0, 10, 160, 0, 10, 169, 43, 10,
        177, 210, 10, 185, 0, 10, 193, 12, 10, 200, 0, 10, 208, 210, 10, 216, 43, 10, 225, 0, 10,
        233, 0, 10, 234, 117, 10, 255, 154, 10, 93, 0, 10, 0, 3, 10, 21, 13, 10, 25, 223, 10, 33,
        0, 10, 41, 10, 10, 49, 0, 10, 56, 186, 10, 64, 79, 10, 72, 0, 10, 81, 0, 10, 89, 79, 10,
        97, 186, 10, 105, 0, 10, 112, 10, 10, 120, 0, 10, 128, 223, 10, 137, 13, 10, 145, 3, 10,
        153, 0, 10, 161, 154, 10, 168, 117, 10, 176, 0, 10, 184, 0, 10, 193, 43, 10, 201, 210, 10,
        209, 0, 10, 217, 12, 10, 224, 0, 10, 232, 210, 10, 238, 43, 10, 255, 0, 10, 198, 0, 10, 0,
        117, 10, 22, 154, 10, 24, 0, 10, 32, 3, 10, 40, 13, 10, 49, 223, 10, 57, 0, 10, 65, 10, 10,
        73, 0, 10, 80, 186, 10, 88, 79, 10, 96, 0, 10, 105, 0, 10, 113, 79, 10, 121, 186, 10, 129,
        0, 10, 136, 10, 10, 145, 0, 10, 153, 226, 10,
    ];

    #[test]
    fn lanczos_matches_pillow_exactly() {
        let l = LanczosH::new(96, 84);
        let mut src = vec![0u8; 2 * 96 * 3];
        for i in 0..96usize {
            let v = if i < 48 { 100 } else { 200 };
            src[i * 3..i * 3 + 3].copy_from_slice(&[
                v,
                ((i * 37) % 256) as u8,
                ((i * i) % 256) as u8,
            ]);
            let o = (96 + i) * 3;
            src[o..o + 3].copy_from_slice(&[
                ((i * 7) % 256) as u8,
                if i % 5 == 0 { 255 } else { 0 },
                10,
            ]);
        }
        let mut out = vec![0u8; 2 * 84 * 3];
        l.apply(&src, 2, &mut out);
        assert_eq!(out.as_slice(), PIL_84);
        let mut fast = vec![0u8; 2 * 84 * 3];
        l.apply_fast(&src, 2, &mut fast);
        assert_eq!(fast.as_slice(), PIL_84);
    }

    #[test]
    fn lanczos_fast_path_equals_the_exact_table_on_noise_and_runs() {
        let l = LanczosH::new(96, 84);
        let mut x = 12345u32;
        let mut rnd = move || {
            x = x.wrapping_mul(1_103_515_245).wrapping_add(12345);
            (x >> 16) as u8
        };
        // Row y has runs of random length 1..=y+1 with random colours (row 0: pure noise).
        let mut src = Vec::with_capacity(84 * 96 * 3);
        for y in 0..84usize {
            let mut left = 0;
            let mut px = [0u8; 3];
            for _ in 0..96 {
                if left == 0 {
                    px = [rnd(), rnd(), rnd()];
                    if y % 4 == 3 {
                        px = [px[0] % 2 * 255; 3];
                    }
                    left = 1 + rnd() as usize % (y + 1);
                }
                left -= 1;
                src.extend_from_slice(&px);
            }
        }
        let (mut a, mut b) = (vec![0u8; 84 * 84 * 3], vec![1u8; 84 * 84 * 3]);
        l.apply(&src, 84, &mut a);
        l.apply_fast(&src, 84, &mut b);
        assert_eq!(a, b);
        // Repeated rows take the row-reuse path.
        let mut rep = src.clone();
        for y in (1..84).step_by(3) {
            rep.copy_within((y - 1) * 288..y * 288, y * 288);
        }
        l.apply(&rep, 84, &mut a);
        l.apply_fast(&rep, 84, &mut b);
        assert_eq!(a, b);
        // The CR mapping (exact black → white) fused into the writes.
        for px in a.chunks_exact_mut(3) {
            if px == [0, 0, 0] {
                px.copy_from_slice(&[255, 255, 255]);
            }
        }
        assert!(a.chunks_exact(3).filter(|p| p == &[255, 255, 255]).count() > 50);
        l.apply_fast_mapped(&rep, 84, &mut b, true);
        assert_eq!(a, b);
    }

    /// The image of `preprocess/golden/make_golden.py`: flat runs (some exact black) and noise.
    fn pattern(w: usize, h: usize) -> Vec<u8> {
        let mut a = Vec::with_capacity(w * h * 3);
        for y in 0..h {
            for x in 0..w {
                if (x / 7 + y / 5) % 3 == 0 {
                    if (x / 7) % 2 == 0 {
                        a.extend_from_slice(&[0, 0, 0]);
                    } else {
                        a.extend_from_slice(&[
                            ((x / 7 * 40) % 256) as u8,
                            ((y / 5 * 60) % 256) as u8,
                            200,
                        ]);
                    }
                } else {
                    for c in 0..3 {
                        a.push(((x * 31 + y * 17 + c * 71 + (x * y) % 13 * 11) % 256) as u8);
                    }
                }
            }
        }
        a
    }

    fn fnv(b: &[u8]) -> u64 {
        b.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &x| {
            (h ^ u64::from(x)).wrapping_mul(0x0100_0000_01b3)
        })
    }

    /// Pillow 13: `Image.fromarray(pattern(13, 11)).resize((5, 17), Image.LANCZOS)`.
    const PIL_13X11_TO_5X17: &[u8] = &[
        3, 1, 2, 0, 0, 0, 92, 4, 19, 137, 69, 176, 61, 167, 149, 2, 2, 3, 0, 0, 0, 55, 20, 49, 142,
        138, 149, 100, 140, 122, 1, 2, 3, 0, 0, 0, 2, 33, 79, 133, 212, 137, 151, 106, 91, 0, 1, 2,
        1, 0, 0, 0, 17, 57, 105, 179, 181, 149, 106, 103, 3, 5, 5, 2, 1, 2, 18, 34, 54, 110, 186,
        189, 132, 104, 112, 1, 1, 1, 0, 0, 0, 32, 56, 66, 143, 207, 136, 126, 91, 105, 0, 0, 0, 0,
        0, 0, 11, 36, 54, 162, 148, 73, 136, 87, 96, 33, 60, 42, 26, 20, 27, 36, 86, 67, 138, 144,
        82, 116, 76, 108, 107, 162, 137, 94, 72, 105, 95, 177, 110, 117, 179, 128, 96, 63, 126,
        132, 128, 174, 137, 105, 168, 98, 186, 144, 169, 137, 105, 140, 59, 118, 146, 70, 134, 113,
        102, 162, 98, 149, 140, 182, 100, 84, 145, 80, 139, 181, 77, 76, 68, 89, 134, 116, 136,
        109, 134, 102, 99, 97, 107, 187, 226, 99, 71, 94, 100, 197, 93, 175, 90, 128, 93, 102, 105,
        101, 188, 184, 115, 103, 102, 125, 194, 104, 203, 98, 177, 63, 105, 109, 108, 185, 71, 122,
        129, 50, 136, 93, 162, 163, 115, 210, 40, 128, 70, 141, 208, 60, 152, 149, 52, 112, 127,
        161, 80, 117, 105, 90, 181, 45, 133, 206, 95, 174, 155, 73, 91, 193, 138, 33, 112, 14, 135,
        213, 41, 115, 196,
    ];

    #[test]
    fn resize_matches_pillow_on_both_axes_down_and_up() {
        let out = resize(&pattern(13, 11), 13, 11, 5, 17).expect("resize");
        assert_eq!(out.as_slice(), PIL_13X11_TO_5X17);
        // FNV-1a 64 of Pillow's bytes (make_golden.py)
        for (w, h, ow, oh, want) in [
            (96, 96, 64, 64, 0xb616_743a_71d4_bafdu64),
            (84, 84, 128, 100, 0x5f1a_0c39_27e5_ed60),
            (84, 84, 64, 64, 0x2f08_3915_a810_4f97),
            (40, 30, 40, 21, 0x497f_d8c6_91df_5a5b),
        ] {
            let out = resize(&pattern(w, h), w, h, ow, oh).expect("resize");
            assert_eq!(out.len(), ow * oh * 3);
            assert_eq!(fnv(&out), want, "{w}×{h} → {ow}×{oh}");
        }
    }

    #[test]
    fn car_racing_matches_pillow_crop_resize_and_black_to_white() {
        let raw = pattern(96, 96);
        let out = car_racing(&raw).expect("96×96");
        assert_eq!(fnv(&out), 0xd55d_2236_30c7_74ae);
        assert_eq!(out.chunks_exact(3).filter(|p| p == &[0, 0, 0]).count(), 0);
        // the model-input rule: a raw frame for an 84 model is exactly this
        assert_eq!(to_model_input(&raw, 96, 96, 84).expect("rule"), out);
        // for another size it is this, resized
        assert_eq!(
            to_model_input(&raw, 96, 96, 64).expect("rule"),
            resize(&out, 84, 84, 64, 64).expect("resize")
        );
    }

    #[test]
    fn model_input_keeps_frames_of_its_size_and_resizes_others() {
        let f = pattern(84, 84);
        assert_eq!(to_model_input(&f, 84, 84, 84).expect("same"), f);
        assert_eq!(
            to_model_input(&f, 84, 84, 64).expect("resize"),
            resize(&f, 84, 84, 64, 64).expect("resize")
        );
    }

    #[test]
    fn wrong_lengths_and_empty_sizes_are_refused() {
        let f = pattern(10, 10);
        assert_eq!(
            resize(&f[..299], 10, 10, 5, 5),
            Err(PreprocessError::Length {
                width: 10,
                height: 10,
                expected: 300,
                actual: 299
            })
        );
        assert!(matches!(
            resize(&f, 10, 10, 0, 5),
            Err(PreprocessError::Empty { .. })
        ));
        assert!(car_racing(&f).is_err());
        assert!(to_model_input(&f, 10, 9, 84).is_err());
        let msg = car_racing(&f).expect_err("short").to_string();
        assert_eq!(msg, "an rgb8 frame of 96×96 has 27648 bytes, got 300");
    }
}
