//! The burn modules and `dropj-kernels` compute the same network: for every preset's topology
//! (kernel sizes, strides, paddings — `ocr`'s padding-1 layers included — at a few channels so
//! the test runs in seconds), the kernels' loss and gradient of a batch equal burn's autodiff on
//! the same weights and noise, and twenty Adam steps follow burn's trajectory. The kernels'
//! networks and their parameter tables are derived from the burn modules (`mirror.rs`), so this
//! is also the test that the derivation is right.

use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use burn::tensor::Distribution;
use dropj_kernels::mdn::{MdnBatch, MdnNet};
use dropj_kernels::vae::{VaeNet, VaeScratch};
use dropj_model_wm::config::ArchConfig;
use dropj_model_wm::mdn::{LstmState, MdnRnn, mdn_loss};
use dropj_model_wm::mirror::{mdn_spec, read_params, vae_spec};
use dropj_model_wm::vae::Vae;
use dropj_world_model::engine::{MdnHostBatch, StageEngine};
use dropj_world_model::fast::KernelsEngine;
use dropj_world_model::grads::read_grads;

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.try_into_vec_as::<f32>().expect("host copy")
}

/// Per tensor: relative L2 error ≤ 1e-3, and every element within 2 % of the tensor's
/// largest gradient. (Element-wise alone is too strict: an activation within rounding of
/// zero can fall on the other side of a ReLU in one of the two engines and move a few
/// first-layer gradients; a wrong factor anywhere moves the L2 error by far more.)
fn assert_tensor_close(name: &str, ours: &[f32], burn: &[f32]) {
    assert_eq!(ours.len(), burn.len(), "{name}: lengths");
    let scale = burn.iter().fold(0f32, |m, v| m.max(v.abs()));
    let (mut diff2, mut norm2) = (0f64, 0f64);
    for (i, (a, b)) in ours.iter().zip(burn).enumerate() {
        assert!(
            (a - b).abs() <= 2e-2 * scale + 1e-6,
            "{name}[{i}]: kernels {a} vs burn {b} (max |burn| {scale})"
        );
        diff2 += f64::from(a - b).powi(2);
        norm2 += f64::from(*b).powi(2);
    }
    let rel = (diff2 / norm2.max(1e-30)).sqrt();
    assert!(
        rel <= 1e-3 || norm2 < 1e-20,
        "{name}: relative L2 error {rel:.2e}"
    );
}

/// `arch` with every channel count scaled so the first layer has 2 (the RGB output stays 3)
/// and an LSTM of 8 units: the same topology, a few thousand parameters.
fn tiny(arch: &ArchConfig) -> ArchConfig {
    let mut a = arch.clone();
    let first = a.vae.encoder[0].out_channels.max(1);
    let shrink = |c: usize| if c == 3 { 3 } else { (c * 2 / first).max(1) };
    for l in a.vae.encoder.iter_mut().chain(a.vae.decoder.iter_mut()) {
        l.out_channels = shrink(l.out_channels);
    }
    a.vae.decoder_input_chw[0] = shrink(a.vae.decoder_input_chw[0]);
    a.mdn.hidden = 8;
    a.validate().expect("the tiny architecture is valid");
    a
}

/// The kernels' loss and gradient of a batch of `n` random frames equal burn's.
fn vae_parity(what: &str, arch: &ArchConfig, n: usize, seed: u64) {
    let ad = Device::flex().autodiff();
    ad.seed(seed);
    let vae = Vae::new(&arch.vae, &ad).expect("vae");
    let (s, d) = (arch.vae.input_size_px, arch.vae.z_dim);
    let x = Tensor::<4>::random([n, 3, s, s], Distribution::Default, &ad);
    let eps = Tensor::<2>::random([n, d], Distribution::Normal(0.0, 1.0), &ad);
    let out = vae.forward_with_eps(x.clone(), eps.clone());
    let loss = vae.loss(&out, x.clone());
    let burn_loss: f32 = loss.total.clone().into_scalar();
    let grads = loss.total.backward();

    let net = VaeNet::new(vae_spec(&vae).expect("spec")).expect("the kernels take the topology");
    let params = read_params(&vae, net.slots()).expect("params");
    let mut g = vec![0f32; net.param_count()];
    let ours = net
        .loss_and_grad(
            &params,
            &host(x),
            &host(eps),
            &mut g,
            &mut VaeScratch::default(),
        )
        .expect("fits");
    assert!(
        (ours.total - burn_loss).abs() < 1e-4 * burn_loss.abs(),
        "{what}: loss kernels {} vs burn {burn_loss}",
        ours.total
    );
    let want = read_grads(&vae, &grads, net.slots()).expect("burn's gradients");
    for slot in net.slots() {
        let name = format!("{what} {}", slot.name);
        assert_tensor_close(&name, &g[slot.range()], &want[slot.range()]);
    }
}

/// The same for the MDN-RNN on a masked batch (padding at the ends of two sequences).
fn mdn_parity(what: &str, arch: &ArchConfig, seed: u64) {
    let ad = Device::flex().autodiff();
    ad.seed(seed);
    let cfg = &arch.mdn;
    let mdn = MdnRnn::new(cfg, &ad);
    let (b, t, d) = (3, 6, cfg.z_dim);
    let z = Tensor::<3>::random([b, t, d], Distribution::Normal(0.0, 1.0), &ad);
    let a = Tensor::<3>::random([b, t, 3], Distribution::Default, &ad);
    let y = Tensor::<3>::random([b, t, d], Distribution::Normal(0.0, 1.0), &ad);
    let mut mask = vec![1f32; b * t];
    mask[t - 1] = 0.0;
    mask[2 * t - 2] = 0.0;
    mask[2 * t - 1] = 0.0;
    let mask_t = Tensor::<2>::from_data(TensorData::new(mask.clone(), [b, t]), &ad);
    let (p, _) = mdn.forward_seq(z.clone(), a.clone(), LstmState::zeros(b, cfg.hidden, &ad));
    let loss = mdn_loss(&p, y.clone(), mask_t);
    let burn_loss: f32 = loss.clone().into_scalar();
    let grads = loss.backward();

    let net = MdnNet::new(mdn_spec(&mdn).expect("spec")).expect("net");
    let params = read_params(&mdn, net.slots()).expect("params");
    let (zv, av, yv) = (host(z), host(a), host(y));
    let batch = MdnBatch {
        b,
        t,
        z: &zv,
        a: &av,
        target: &yv,
        mask: &mask,
    };
    let mut g = vec![0f32; net.param_count()];
    let ours = net.loss_and_grad(&params, &batch, &mut g).expect("fits");
    assert!(
        (ours - burn_loss).abs() < 1e-4 * burn_loss.abs().max(1.0),
        "{what}: loss kernels {ours} vs burn {burn_loss}"
    );
    let want = read_grads(&mdn, &grads, net.slots()).expect("burn's gradients");
    for slot in net.slots() {
        let name = format!("{what} {}", slot.name);
        assert_tensor_close(&name, &g[slot.range()], &want[slot.range()]);
    }
}

#[test]
fn kernels_match_burn_on_every_preset_s_vae_topology() {
    for (i, name) in ArchConfig::PRESETS.iter().enumerate() {
        let arch = tiny(&ArchConfig::preset(name).expect("preset"));
        vae_parity(&format!("{name} (tiny)"), &arch, 3, 5 + i as u64);
    }
}

/// A focus region weighing the lower middle of the frame ×6.
fn a_focus() -> dropj_model_wm::config::Focus {
    dropj_model_wm::config::Focus {
        x0: 0.3,
        x1: 0.7,
        y0: 0.6,
        y1: 1.0,
        weight: 6.0,
    }
}

#[test]
fn kernels_match_burn_with_a_focus_region_weighing_the_squared_error() {
    let mut arch = tiny(&ArchConfig::preset("cr").expect("preset"));
    arch.vae.focus = Some(a_focus());
    vae_parity("cr (tiny) with focus", &arch, 3, 17);
}

#[test]
fn kernels_match_burn_with_the_detail_term_and_a_focus() {
    let mut arch = tiny(&ArchConfig::preset("cr").expect("preset"));
    arch.vae.detail = Some(dropj_model_wm::config::Detail {
        kernel: 7,
        weight: 10.0,
    });
    vae_parity("cr (tiny) with detail", &arch, 3, 19);
    arch.vae.focus = Some(a_focus());
    vae_parity("cr (tiny) with detail and focus", &arch, 3, 23);
}

#[test]
fn kernels_match_burn_on_the_quick_vae_at_full_size() {
    vae_parity("quick", &ArchConfig::quick(), 3, 5);
}

#[test]
fn kernels_match_burn_on_every_preset_s_mdn_rnn_with_and_without_residual_means() {
    for (i, name) in ArchConfig::PRESETS.iter().enumerate() {
        let mut arch = tiny(&ArchConfig::preset(name).expect("preset"));
        for residual in [false, true] {
            arch.mdn.residual = residual;
            let what = format!("{name} (tiny, residual {residual})");
            mdn_parity(&what, &arch, 6 + i as u64);
        }
    }
    let mut quick = ArchConfig::quick();
    quick.mdn.hidden = 24;
    mdn_parity("quick, 24 units", &quick, 6);
}

#[test]
fn twenty_adam_steps_on_the_kernels_follow_burns_trajectory() {
    use burn::grad_clipping::GradientClippingConfig;
    let ad = Device::flex().autodiff();
    ad.seed(7);
    let mut cfg = ArchConfig::quick().mdn;
    cfg.hidden = 24;
    let mut mdn = MdnRnn::new(&cfg, &ad);
    let mut engine = KernelsEngine::new(&mdn, 0, Some(1.0)).expect("engine");
    let mut optim = AdamConfig::new()
        .with_grad_clipping(Some(GradientClippingConfig::Value(1.0)))
        .init();
    let (b, t, d) = (4, 8, cfg.z_dim);
    let mut losses = Vec::new();
    for step in 0..20 {
        let z = Tensor::<3>::random([b, t, d], Distribution::Normal(0.0, 1.0), &ad);
        let a = Tensor::<3>::random([b, t, 3], Distribution::Default, &ad);
        // targets near the inputs, as at 50 Hz, so the model has something to learn
        let y = z.clone() + Tensor::<3>::random([b, t, d], Distribution::Normal(0.0, 0.1), &ad);
        let batch = MdnHostBatch {
            b,
            len: t,
            d,
            zin: host(z.clone()),
            act: host(a.clone()),
            zt: host(y.clone()),
            mask: vec![1f32; b * t],
        };
        let ours = engine.step(batch, 1e-2).expect("step");
        let mask_t = Tensor::<2>::ones([b, t], &ad);
        let (p, _) = mdn.forward_seq(z, a, LstmState::zeros(b, cfg.hidden, &ad));
        let loss = mdn_loss(&p, y, mask_t);
        let theirs: f32 = loss.clone().into_scalar();
        let grads = GradientsParams::from_grads(loss.backward(), &mdn);
        mdn = optim.step(1e-2, mdn, grads);
        assert!(
            (ours - theirs).abs() < 2e-3 * theirs.abs().max(1.0),
            "step {step}: kernels loss {ours} vs burn {theirs}"
        );
        losses.push(theirs);
    }
    assert!(
        losses[19] < losses[0],
        "training lowers the loss: {losses:?}"
    );
    let net = MdnNet::new(mdn_spec(&mdn).expect("spec")).expect("net");
    let mut stored = mdn.clone();
    engine.store(&mut stored).expect("store");
    let ours = read_params(&stored, net.slots()).expect("kernels' weights");
    let theirs = read_params(&mdn, net.slots()).expect("burn's weights");
    assert_tensor_close("params after 20 steps", &ours, &theirs);
}
