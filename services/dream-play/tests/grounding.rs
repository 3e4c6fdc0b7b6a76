//! Long dreams stay on the VAE's manifold: a residual MDN head that integrates a constant
//! change (every mean z_t + 0.05) walks an ungrounded τ = 1 dream's latents far from anything
//! the VAE encodes, while dream play's grounding (z ← μ(decode(z)) after every step) keeps them
//! where the encoder puts frames; `auto`, the default, grounds exactly the residual heads.

use burn::module::Param;
use burn::prelude::*;
use dropj_dream_play::model::{DreamModel, Grounding};
use dropj_model_wm::checkpoint::Manifest;
use dropj_model_wm::config::{ArchConfig, TrainConfig};
use dropj_model_wm::{StepMode, WorldModel, WorldModelState};
use dropj_protocol::msg::CarAction;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The quick VAE (seeded random weights) with an MDN head whose every output is its bias:
/// means z_t + 0.05 when `residual` (0.05 otherwise), log σ = −3, a uniform mixture.
fn constant_head(residual: bool) -> DreamModel {
    let device = Device::flex();
    device.seed(11);
    let mut arch = ArchConfig::quick();
    arch.mdn.hidden = 8;
    arch.mdn.residual = residual;
    let mut wm = WorldModel::new(&arch, &device).expect("model");
    let k = arch.mdn.mixtures;
    let out = arch.mdn.z_dim * 3 * k;
    // Per dimension: logmix 0 (uniform) | mean 0.05 | logstd −3 (σ ≈ 0.05).
    let bias: Vec<f32> = (0..out)
        .map(|i| match (i % (3 * k)) / k {
            0 => 0.0,
            1 => 0.05,
            _ => -3.0,
        })
        .collect();
    wm.mdn.head.weight = Param::from_tensor(Tensor::zeros([8, out], &device));
    wm.mdn.head.bias = Some(Param::from_tensor(Tensor::from_data(
        TensorData::new(bias, [out]),
        &device,
    )));
    DreamModel::from_parts(wm, Manifest::new(arch, TrainConfig::default()), device)
}

/// Largest |z_j| over a dream of `steps` steps from `start`, steering in runs of 30 steps.
fn max_abs_z(model: &DreamModel, start: &WorldModelState, steps: usize) -> f32 {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut s = vec![start.clone(); 2];
    let mut worst = 0f32;
    for t in 0..steps {
        let steer = [-1.0, 0.0, 1.0][(t / 30) % 3];
        let a = vec![
            CarAction {
                steer,
                gas: 1.0,
                brake: 0.0,
            };
            2
        ];
        s = model
            .step(&s, &a, StepMode::Sample(1.0), &mut rng)
            .expect("step");
        for st in &s {
            assert!(st.z.iter().all(|v| v.is_finite()), "z finite at step {t}");
            worst = st.z.iter().fold(worst, |m, v| m.max(v.abs()));
        }
    }
    worst
}

#[test]
fn grounded_dreams_keep_z_where_the_encoder_puts_frames() {
    let mut model = constant_head(true);
    assert_eq!(model.grounding(), Grounding::Auto);
    assert!(model.grounds(), "auto grounds a residual head");
    // Where the encoder puts frames: μ of flat frames from black to white.
    let frames: Vec<Vec<u8>> = (0..=8u8)
        .map(|v| vec![v * 31; model.size_px() * model.size_px() * 3])
        .collect();
    let refs: Vec<&[u8]> = frames.iter().map(Vec::as_slice).collect();
    let mus = model.encode(&refs).expect("encode");
    let real = mus.iter().flatten().fold(0f32, |m, v| m.max(v.abs()));
    let start = model.initial_state(mus[4].clone());
    let grounded = max_abs_z(&model, &start, 300);
    model.set_grounding(Grounding::Off);
    assert!(!model.grounds());
    let off = max_abs_z(&model, &start, 300);
    eprintln!("max |z|: flat frames {real:.3}, grounded dream {grounded:.3}, ungrounded {off:.3}");
    // Ungrounded: 300 steps of +0.05 take every dimension past 15.
    assert!(
        off > 10.0,
        "the ungrounded residual dream should drift ({off})"
    );
    assert!(
        grounded < 0.1 * off && grounded < 10.0 * real.max(0.1),
        "grounded dream |z| {grounded} (frames' μ up to {real}, ungrounded {off})"
    );
    // The reference's head is not grounded by default.
    assert!(
        !constant_head(false).grounds(),
        "auto leaves a direct head alone"
    );
}
