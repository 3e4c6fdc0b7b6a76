//! Times one kernels VAE training step (batch 32, real frames) with a checkpoint's trained
//! weights and with fresh ones, three rounds alternating: a trained model that meets subnormal
//! floats shows up as slower steps.
//!
//! `cargo run --example vae_step_speed -- CHECKPOINT_DIR RECORDINGS_DIR`

use burn::prelude::*;
use dropj_model_wm::checkpoint;
use dropj_model_wm::model::WorldModel;
use dropj_world_model::fast::KernelsEngine;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let (Some(ckpt), Some(data)) = (args.get(1), args.get(2)) else {
        anyhow::bail!("usage: vae_step_speed CHECKPOINT_DIR RECORDINGS_DIR");
    };
    let dev = Device::flex();
    let (trained, man) = checkpoint::load(std::path::Path::new(ckpt), None, &dev)?;
    let fresh = WorldModel::new(&man.arch, &dev)?;
    let size = man.arch.vae.input_size_px;
    let episodes = dropj_world_model::dataset_io::load_recordings(&[data.into()])?;
    let prepared = episodes
        .iter()
        .take(3)
        .map(|e| dropj_world_model::data::prepare(e, size).map_err(anyhow::Error::msg))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let frames: Vec<&[u8]> = prepared
        .iter()
        .flat_map(|e| e.frames.iter().step_by(7).map(|f| f.as_slice()))
        .collect();
    anyhow::ensure!(frames.len() >= 12 * 32, "need at least 384 frames");
    for round in 0..3 {
        for (name, m) in [("trained", &trained), ("fresh", &fresh)] {
            let mut engine = KernelsEngine::new(&m.vae, 1, None)?;
            let mut ms: Vec<f64> = (0..12)
                .map(|i| {
                    let t = std::time::Instant::now();
                    engine
                        .step(frames[i * 32..(i + 1) * 32].to_vec(), 1e-5)
                        .map(|_| t)
                })
                .map(|t| t.map(|t| t.elapsed().as_secs_f64() * 1e3))
                .collect::<Result<_, _>>()?;
            ms.sort_by(f64::total_cmp);
            println!("round {round} {name}: median {:.1} ms", ms[ms.len() / 2]);
        }
    }
    Ok(())
}
