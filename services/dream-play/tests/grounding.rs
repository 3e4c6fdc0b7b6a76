//! Long dreams stay on the VAE's manifold: with dream play's default grounding of a
//! residual-head checkpoint (z ← μ(decode(z)) after every step) a 600-step τ = 1 dream's
//! latents stay within the range of the μ of real frames, while the reference's ungrounded step
//! lets them drift away, so that the decoder paints frames no real frame resembles. The tiny
//! road-world model of the other tests (the quick preset; residual head when it drifts).

mod common;

use dropj_dream_play::model::{DreamModel, Grounding};
use dropj_dream_play::start::{EnvKind, start_states};
use dropj_protocol::msg::CarAction;
use dropj_world_model::{StepMode, WorldModelState};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Largest |z_j| over a dream of `steps` steps from `start`, steering in runs of 30 steps.
fn max_abs_z(model: &DreamModel, start: &WorldModelState, steps: usize) -> f32 {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut s = vec![start.clone(); 4];
    let mut worst = 0f32;
    for t in 0..steps {
        let steer = [-1.0, 0.0, 1.0][(t / 30) % 3];
        let a = vec![
            CarAction {
                steer,
                gas: 1.0,
                brake: 0.0,
            };
            4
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
fn grounded_dreams_keep_z_where_real_frames_put_it() {
    let ckpt = common::checkpoint();
    let tmp = common::tmp("grounding");
    let rec = tmp.path().join("real.mcap");
    common::write_recording(&rec, 1, 80, 4);
    let mut model = DreamModel::load(&ckpt).expect("checkpoint loads");
    // Auto (the default) grounds exactly the residual heads.
    assert_eq!(model.grounding(), Grounding::Auto);
    assert_eq!(model.grounds(), model.manifest().arch.mdn.residual);
    let start = start_states(&model, std::slice::from_ref(&rec), EnvKind::Cr, 0)
        .expect("start state")
        .remove(0)
        .state;
    // The range of μ over real road-world frames, every offset the world has.
    let frames: Vec<Vec<u8>> = (-36..=36).map(|o| common::road_frame(o as f32)).collect();
    let refs: Vec<&[u8]> = frames.iter().map(Vec::as_slice).collect();
    let real = model
        .encode(&refs)
        .expect("encode")
        .into_iter()
        .flatten()
        .fold(0f32, |m, v| m.max(v.abs()));
    model.set_grounding(Grounding::Reencode);
    assert!(model.grounds());
    let grounded = max_abs_z(&model, &start, 600);
    model.set_grounding(Grounding::Off);
    let off = max_abs_z(&model, &start, 600);
    eprintln!("max |z|: real frames {real:.2}, grounded dream {grounded:.2}, ungrounded {off:.2}");
    assert!(
        grounded <= 1.5 * real,
        "grounded dream |z| {grounded} beyond real frames' {real}"
    );
    assert!(
        off > grounded,
        "the ungrounded dream should wander further ({off} vs {grounded})"
    );
}
