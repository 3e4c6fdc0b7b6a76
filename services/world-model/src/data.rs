//! Training data in memory: episodes of rgb8 frames and actions, frame preprocessing, tensor
//! batches, the episode split, and a synthetic action-driven data set for tests and demos.
//!
//! Preprocessing follows the reference (§1.1): a raw 96×96 Car Racing frame is cropped to rows
//! 0..84, resized to 84×84 and exact black becomes white; frames already at the model's size
//! (the simulator records preprocessed frames) only get scaled to [0, 1] (always ÷255, never
//! the original's data-dependent check); other sizes are resized bilinearly (not Lanczos).
//! Reading MCAP recordings is the dataset crate's job (`dataset_io.rs` adapts it).

use burn::prelude::*;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// One episode: `frames[k]` is the observation after step k (k = 0: reset) and `actions[k]`
/// takes `frames[k]` to `frames[k + 1]` (so `actions.len() + 1 == frames.len()`).
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeData {
    /// Where it came from (file and episode), for messages.
    pub name: String,
    /// Frame width in pixels.
    pub width: usize,
    /// Frame height in pixels.
    pub height: usize,
    /// rgb8 frames, `width · height · 3` bytes each.
    pub frames: Vec<Vec<u8>>,
    /// `[steer, gas, brake]` per transition (raw, unscaled).
    pub actions: Vec<[f32; 3]>,
}

impl EpisodeData {
    /// Checks the frame sizes and the frames/actions length convention.
    pub fn validate(&self) -> Result<(), String> {
        if self.frames.is_empty() {
            return Err(format!("{}: no frames", self.name));
        }
        if self.actions.len() + 1 != self.frames.len() {
            return Err(format!(
                "{}: {} frames but {} actions (need frames = actions + 1)",
                self.name,
                self.frames.len(),
                self.actions.len()
            ));
        }
        let want = self.width * self.height * 3;
        if let Some(i) = self.frames.iter().position(|f| f.len() != want) {
            return Err(format!(
                "{}: frame {i} has {} bytes, expected {want}",
                self.name,
                self.frames[i].len()
            ));
        }
        Ok(())
    }
}

/// Frames of `size`×`size` rgb8 ready for the model (bytes; scaled to [0, 1] when batched).
#[derive(Debug, Clone)]
pub struct PreparedEpisode {
    /// Source name.
    pub name: String,
    /// Preprocessed rgb8 frames, HWC, `size² · 3` bytes each.
    pub frames: Vec<Vec<u8>>,
    /// Actions, as in [`EpisodeData`].
    pub actions: Vec<[f32; 3]>,
}

fn resize_bilinear(src: &[u8], w: usize, h: usize, ow: usize, oh: usize) -> Vec<u8> {
    let mut out = vec![0u8; ow * oh * 3];
    for y in 0..oh {
        let fy = ((y as f32 + 0.5) * h as f32 / oh as f32 - 0.5).clamp(0.0, (h - 1) as f32);
        let y0 = fy.floor() as usize;
        let y1 = (y0 + 1).min(h - 1);
        let wy = fy - y0 as f32;
        for x in 0..ow {
            let fx = ((x as f32 + 0.5) * w as f32 / ow as f32 - 0.5).clamp(0.0, (w - 1) as f32);
            let x0 = fx.floor() as usize;
            let x1 = (x0 + 1).min(w - 1);
            let wx = fx - x0 as f32;
            for c in 0..3 {
                let p = |xx: usize, yy: usize| src[(yy * w + xx) * 3 + c] as f32;
                let v = (1.0 - wy) * ((1.0 - wx) * p(x0, y0) + wx * p(x1, y0))
                    + wy * ((1.0 - wx) * p(x0, y1) + wx * p(x1, y1));
                out[(y * ow + x) * 3 + c] = v.round().clamp(0.0, 255.0) as u8;
            }
        }
    }
    out
}

/// Preprocesses one rgb8 frame to `size`×`size` (see the module doc for the rules).
pub fn preprocess_frame(rgb: &[u8], width: usize, height: usize, size: usize) -> Vec<u8> {
    if width == size && height == size {
        return rgb.to_vec();
    }
    if width == 96 && height == 96 && size == 84 {
        // Car Racing raw frame: crop the indicator bar, squeeze the width, black → white.
        let cropped = &rgb[..96 * 84 * 3];
        let mut out = resize_bilinear(cropped, 96, 84, 84, 84);
        for px in out.chunks_exact_mut(3) {
            if px == [0, 0, 0] {
                px.copy_from_slice(&[255, 255, 255]);
            }
        }
        return out;
    }
    resize_bilinear(rgb, width, height, size, size)
}

/// Preprocesses every frame of `ep` to the model's input size.
pub fn prepare(ep: &EpisodeData, size: usize) -> Result<PreparedEpisode, String> {
    ep.validate()?;
    Ok(PreparedEpisode {
        name: ep.name.clone(),
        frames: ep
            .frames
            .iter()
            .map(|f| preprocess_frame(f, ep.width, ep.height, size))
            .collect(),
        actions: ep.actions.clone(),
    })
}

/// NCHW float tensor in [0, 1] from rgb8 HWC frames of `size`².
pub fn frames_to_tensor(frames: &[&[u8]], size: usize, device: &Device) -> Tensor<4> {
    let mut v = Vec::new();
    frames_to_nchw_into(frames, size, &mut v);
    Tensor::from_data(TensorData::new(v, [frames.len(), 3, size, size]), device)
}

/// rgb8 HWC frames → NCHW f32 in [0, 1] on the host, into `v` (resized; the kernels' input).
pub fn frames_to_nchw_into(frames: &[&[u8]], size: usize, v: &mut Vec<f32>) {
    let plane = size * size;
    v.clear();
    v.resize(frames.len() * 3 * plane, 0.0);
    for (i, f) in frames.iter().enumerate() {
        let base = i * 3 * plane;
        for (p, px) in f.chunks_exact(3).enumerate().take(plane) {
            v[base + p] = px[0] as f32 / 255.0;
            v[base + plane + p] = px[1] as f32 / 255.0;
            v[base + 2 * plane + p] = px[2] as f32 / 255.0;
        }
    }
}

/// rgb8 HWC frames from an NCHW tensor in [0, 1] (values are clamped and rounded).
pub fn tensor_to_frames(t: Tensor<4>) -> Result<Vec<Vec<u8>>, crate::model::ModelError> {
    let [n, _, h, w] = t.dims();
    let v = crate::model::read_vec_n(t)?;
    let plane = h * w;
    Ok((0..n)
        .map(|i| {
            let base = i * 3 * plane;
            let mut out = vec![0u8; plane * 3];
            for p in 0..plane {
                for c in 0..3 {
                    out[p * 3 + c] =
                        (v[base + c * plane + p] * 255.0).round().clamp(0.0, 255.0) as u8;
                }
            }
            out
        })
        .collect())
}

/// Splits episode indices into (train, validation) by episode, shuffled with `seed`; the
/// validation set gets at least one episode when there are two or more.
pub fn split_episodes(n: usize, val_fraction: f64, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let mut idx: Vec<usize> = (0..n).collect();
    idx.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    let mut n_val = (n as f64 * val_fraction).round() as usize;
    if n >= 2 {
        n_val = n_val.clamp(1, n - 1);
    } else {
        n_val = 0;
    }
    let val = idx[..n_val].to_vec();
    let train = idx[n_val..].to_vec();
    (train, val)
}

/// A synthetic action-driven data set: a red car-like square on a scrolling striped road.
/// Steering moves the square sideways, gas/brake change the scroll speed, so frames depend
/// on the action history and a dynamics model has something real to learn.
pub fn synthetic_episodes(
    n_episodes: usize,
    steps: usize,
    size: usize,
    seed: u64,
) -> Vec<EpisodeData> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n_episodes)
        .map(|e| {
            let mut x = size as f32 / 2.0;
            let mut speed = 0.0f32;
            let mut scroll = 0.0f32;
            let mut frames = vec![render_synthetic(size, x, scroll)];
            let mut actions = Vec::with_capacity(steps);
            let mut a = [0.0f32, 0.0, 0.0];
            for _ in 0..steps {
                if rng.random::<f32>() < 0.15 {
                    a = [
                        [-1.0f32, 0.0, 1.0][rng.random_range(0..3)],
                        if rng.random::<f32>() < 0.6 { 1.0 } else { 0.0 },
                        if rng.random::<f32>() < 0.15 { 0.8 } else { 0.0 },
                    ];
                }
                speed = (speed + 0.3 * a[1] - 0.6 * a[2] - 0.02 * speed).clamp(0.0, 4.0);
                x = (x + 1.5 * a[0]).clamp(6.0, size as f32 - 6.0);
                scroll = (scroll + speed) % 16.0;
                actions.push(a);
                frames.push(render_synthetic(size, x, scroll));
            }
            EpisodeData {
                name: format!("synthetic-{e}"),
                width: size,
                height: size,
                frames,
                actions,
            }
        })
        .collect()
}

fn render_synthetic(size: usize, car_x: f32, scroll: f32) -> Vec<u8> {
    let mut f = vec![0u8; size * size * 3];
    let road_l = size / 5;
    let road_r = size - size / 5;
    for y in 0..size {
        let stripe = ((y as f32 + scroll) % 16.0) < 8.0;
        for x in 0..size {
            let px = if x < road_l || x >= road_r {
                if stripe {
                    [100, 200, 100]
                } else {
                    [100, 230, 100]
                }
            } else if (x == size / 2 || x == size / 2 + 1) && stripe {
                [230, 230, 230]
            } else {
                [105, 105, 105]
            };
            f[(y * size + x) * 3..(y * size + x) * 3 + 3].copy_from_slice(&px);
        }
    }
    let cy = size * 3 / 4;
    for y in cy.saturating_sub(4)..(cy + 4).min(size) {
        for x in 0..size {
            if (x as f32 - car_x).abs() < 3.5 {
                f[(y * size + x) * 3..(y * size + x) * 3 + 3].copy_from_slice(&[204, 0, 0]);
            }
        }
    }
    f
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raw_car_racing_frames_are_cropped_resized_and_black_becomes_white() {
        let mut raw = vec![0u8; 96 * 96 * 3];
        // bottom 12 rows (indicator bar) grey, a green top-left pixel
        for px in raw[84 * 96 * 3..].chunks_exact_mut(3) {
            px.copy_from_slice(&[50, 50, 50]);
        }
        let out = preprocess_frame(&raw, 96, 96, 84);
        assert_eq!(out.len(), 84 * 84 * 3);
        assert!(
            out.chunks_exact(3).all(|p| p == [255, 255, 255]),
            "bar must be cropped"
        );
        let same = preprocess_frame(&raw[..84 * 84 * 3], 84, 84, 84);
        assert_eq!(same, raw[..84 * 84 * 3].to_vec());
    }

    #[test]
    fn tensor_round_trip_keeps_bytes() {
        let eps = synthetic_episodes(1, 2, 16, 3);
        let device = Device::flex();
        let refs: Vec<&[u8]> = eps[0].frames.iter().map(|f| f.as_slice()).collect();
        let t = frames_to_tensor(&refs, 16, &device);
        assert_eq!(t.dims(), [3, 3, 16, 16]);
        let back = tensor_to_frames(t).expect("read");
        assert_eq!(back, eps[0].frames);
    }

    #[test]
    fn split_is_by_episode_and_disjoint() {
        let (tr, va) = split_episodes(10, 0.2, 1);
        assert_eq!(va.len(), 2);
        assert_eq!(tr.len(), 8);
        assert!(va.iter().all(|v| !tr.contains(v)));
        assert_eq!(split_episodes(10, 0.2, 1), (tr, va));
    }

    #[test]
    fn synthetic_episodes_follow_the_length_convention_and_react_to_actions() {
        let eps = synthetic_episodes(2, 30, 32, 7);
        for e in &eps {
            e.validate().expect("valid");
        }
        assert_ne!(eps[0].frames[0], eps[0].frames[30]);
    }
}
