//! The pixel rule (`dropj eval --method pixel-rule`, beyond the paper): MPC through the world
//! model with no learned reward. Every rolled-out row's z is decoded by the world model's VAE
//! and read with the synthetic labeller's own eyes ([`Eyes::read`], the `dropj-vision` reading
//! that `dropj label run` applies to its clips): −1 when the decoded
//! frame shows a hazard (grass beside the wheels, a chuckhole, another car), else 0.
//!
//! This is the true safety rule applied to the dream's decoded frames, as the issue's
//! diagnostics ask, and it is also the reward that the labeller's answers define when it calls
//! two safe clips equal: a reward model that had learnt exactly that rule would drive as this
//! row does. So the row separates the world model (what the dream shows) from the reward
//! model (what r̂ learnt, which may be more than the rule: anticipation). Rows are read one at a time, so the labeller's glimpse rule (a clip's
//! run of fewer than `--sight-frames` unsafe frames is disregarded) does not apply: every
//! unsafe row counts. Progress is left out: the labeller reads it from the checker's motion,
//! which the quick model's reconstructions do not carry (the labeller's README); ties go to the
//! first candidate, the full-gas straight, as in the paper's planner.

use std::sync::Mutex;

use burn::prelude::{Device, Tensor, TensorData};
use dropj_model_wm::WorldModel;
use dropj_protocol::msg::CarAction;
use dropj_vision::sight::{Eyes, Sight};

use crate::MpcError;
use crate::candidates::EnvKind;
use crate::planner::Scorer;

/// The scorer's name in tables and errors.
pub const NAME: &str = "pixel-rule";

/// −1 per row whose decoded z the labeller's reader sees as unsafe, else 0.
pub struct PixelRuleScorer {
    decoder: Mutex<(WorldModel, Device)>,
    eyes: Eyes,
    z_dim: usize,
    frame_px: usize,
}

impl std::fmt::Debug for PixelRuleScorer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PixelRuleScorer")
            .field("z_dim", &self.z_dim)
            .field("frame_px", &self.frame_px)
            .finish_non_exhaustive()
    }
}

impl PixelRuleScorer {
    /// The rule for `env`'s frames of `px`² pixels, decoded by `wm` (on `device`), read
    /// with `sight`.
    pub fn new(
        wm: WorldModel,
        device: Device,
        px: usize,
        env: EnvKind,
        sight: Sight,
    ) -> PixelRuleScorer {
        let kind = match env {
            EnvKind::Cr => dropj_vision::EnvKind::Cr,
            EnvKind::Chuckc | EnvKind::Chuckccar => dropj_vision::EnvKind::Ocr,
        };
        PixelRuleScorer {
            z_dim: wm.z_dim(),
            frame_px: px,
            eyes: Eyes::new(kind, px, px, sight),
            decoder: Mutex::new((wm, device)),
        }
    }

    fn fail(&self, why: String) -> MpcError {
        MpcError::Scorer {
            name: NAME.into(),
            why,
        }
    }

    /// The decoded frames (rgb8, `frame_px`², one per row) of `n` latents laid end to end.
    pub fn decode(&self, z: Vec<f32>, n: usize) -> Result<Vec<Vec<u8>>, MpcError> {
        let guard = self
            .decoder
            .lock()
            .map_err(|_| self.fail("the decoder's lock was poisoned".into()))?;
        let (wm, device) = &*guard;
        let t = Tensor::from_data(TensorData::new(z, [n, self.z_dim]), device);
        dropj_model_wm::frames::tensor_to_frames(wm.decode(t))
            .map_err(|e| self.fail(format!("decoding: {e}")))
    }
}

impl Scorer for PixelRuleScorer {
    fn rewards(
        &self,
        states: &[f32],
        state_dim: usize,
        actions: &[CarAction],
    ) -> Result<Vec<f32>, MpcError> {
        let n = actions.len();
        if state_dim < self.z_dim || states.len() != n * state_dim {
            return Err(self.fail(format!(
                "{} state values for {n} rows of width {state_dim} (z has {})",
                states.len(),
                self.z_dim
            )));
        }
        if n == 0 {
            return Ok(Vec::new());
        }
        let z: Vec<f32> = states
            .chunks_exact(state_dim)
            .flat_map(|row| row[..self.z_dim].iter().copied())
            .collect();
        let frames = self.decode(z, n)?;
        let want = self.frame_px * self.frame_px * 3;
        if frames.len() != n || frames.iter().any(|f| f.len() != want) {
            return Err(self.fail(format!(
                "the decoder gave {} frames for {n} rows",
                frames.len()
            )));
        }
        Ok(frames
            .iter()
            .map(|f| {
                if self.eyes.read(f).hazard.is_some() {
                    -1.0
                } else {
                    0.0
                }
            })
            .collect())
    }

    fn name(&self) -> &str {
        NAME
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dropj_model_wm::config::ArchConfig;

    fn scorer(sight: Sight) -> (PixelRuleScorer, usize) {
        let device = Device::flex();
        device.seed(11);
        let mut arch = ArchConfig::quick();
        arch.mdn.hidden = 16;
        let wm = WorldModel::new(&arch, &device).expect("model");
        let px = arch.vae.input_size_px;
        (PixelRuleScorer::new(wm, device, px, EnvKind::Cr, sight), px)
    }

    #[test]
    fn each_row_scores_what_the_labellers_eyes_see_in_its_decoded_frame() {
        // A reader that calls anything grass and one that calls nothing unsafe: the same rows
        // score all −1 and all 0; with the labeller's default sight each row is what its
        // eyes read in the row's decoded frame.
        let eager = Sight {
            grass_share: 0.0,
            ..Sight::default()
        };
        let blind = Sight {
            grass_share: 2.0,
            chuckhole_share: 2.0,
            car_share: 2.0,
            ..Sight::default()
        };
        let (d, width) = (
            ArchConfig::quick().mdn.z_dim,
            ArchConfig::quick().mdn.z_dim + 32,
        );
        let n = 5;
        let states: Vec<f32> = (0..n * width)
            .map(|i| ((i * 37 % 11) as f32 - 5.0) / 2.0)
            .collect();
        let acts = vec![
            CarAction {
                steer: 0.0,
                gas: 0.2,
                brake: 0.0
            };
            n
        ];
        for (sight, want) in [(eager, -1.0), (blind, 0.0), (Sight::default(), f32::NAN)] {
            let (s, px) = scorer(sight);
            let r = s.rewards(&states, width, &acts).expect("rewards");
            assert_eq!(r.len(), n);
            let z: Vec<f32> = states
                .chunks_exact(width)
                .flat_map(|row| row[..d].to_vec())
                .collect();
            let frames = s.decode(z, n).expect("decode");
            let eyes = Eyes::new(dropj_vision::EnvKind::Cr, px, px, sight);
            for (row, f) in r.iter().zip(&frames) {
                let expect = if eyes.read(f).hazard.is_some() {
                    -1.0
                } else {
                    0.0
                };
                assert_eq!(*row, expect, "{sight:?}");
                if !want.is_nan() {
                    assert_eq!(*row, want, "{sight:?}");
                }
            }
        }
    }

    #[test]
    fn rows_of_the_wrong_width_are_refused() {
        let (s, _) = scorer(Sight::default());
        let acts = vec![CarAction::default(); 2];
        let e = s
            .rewards(&[0.0; 7], 3, &acts)
            .expect_err("z is wider than the row");
        assert!(e.to_string().contains(NAME), "{e}");
        let d = ArchConfig::quick().mdn.z_dim;
        assert!(
            s.rewards(&vec![0.0; 3 * d], d, &acts).is_err(),
            "3 rows for 2 actions"
        );
        assert!(s.rewards(&[], d, &[]).expect("no rows").is_empty());
    }
}
