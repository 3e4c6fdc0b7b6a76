//! Frames ↔ tensors: the model's input is rgb8 HWC frames of `size`² bytes × 3 scaled to
//! [0, 1] (always ÷255, never the original's data-dependent check), NCHW; its output is turned
//! back into rgb8 frames by clamping and rounding. Preprocessing of a frame of another size is
//! `dropj-preprocess`'s rule, shared with the simulator and the ROS 2 bridge.

use burn::prelude::*;

use crate::model::ModelError;

/// Preprocesses one rgb8 frame to `size`×`size` with `dropj-preprocess`'s rule (frames
/// already at the size are kept, a raw 96×96 Car Racing frame gets the reference's
/// preprocessing, other sizes Pillow-exact Lanczos); the frame must have `width · height · 3`
/// bytes.
pub fn preprocess_frame(
    rgb: &[u8],
    width: usize,
    height: usize,
    size: usize,
) -> Result<Vec<u8>, dropj_preprocess::PreprocessError> {
    dropj_preprocess::to_model_input(rgb, width, height, size)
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
pub fn tensor_to_frames(t: Tensor<4>) -> Result<Vec<Vec<u8>>, ModelError> {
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
