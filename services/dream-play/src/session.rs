//! A dream-play run: the model, the start states, the output directory and the run's
//! metadata, and the episodes it opens. Episode `n` starts from start state `n mod len` (so a
//! restarted run that continues at the next episode number keeps the reference's cycle) and
//! samples with its own seeded ChaCha stream. [`Run::open`] decodes the start frame and writes
//! step 0; [`Live::advance`] applies the steps a batched model call produced.

use std::path::PathBuf;

use dropj_model_wm::{StepMode, WorldModelState};
use dropj_protocol::msg::CarAction;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::PlayError;
use crate::model::DreamModel;
use crate::record::{EpisodeWriter, RunMeta};
use crate::start::StartState;
use crate::vision;

/// The parts of a run.
pub struct Run<'m> {
    /// The embedded world model.
    pub model: &'m DreamModel,
    /// Start states, cycled through by episode number.
    pub starts: Vec<StartState>,
    /// Where D goes.
    pub out: PathBuf,
    /// What every file's metadata says.
    pub meta: RunMeta,
}

/// One episode being played.
pub struct Live {
    /// Its writer (episode number, steps so far).
    pub writer: EpisodeWriter,
    /// The current dream state.
    pub state: WorldModelState,
    /// Its decoded frame, rgb8, `size_px²`.
    pub frame: Vec<u8>,
}

impl Run<'_> {
    /// The sampling mode: τ-sampling as the reference's dream play.
    pub fn mode(&self) -> StepMode {
        StepMode::Sample(self.meta.temperature)
    }

    /// Opens episode `n`: its start state, frame and file (step 0 written).
    pub fn open(&self, n: u64) -> Result<Live, PlayError> {
        let len = self.starts.len().max(1) as u64;
        let start = self
            .starts
            .get((n % len) as usize)
            .ok_or_else(|| PlayError::Recordings("no start states".into()))?;
        let frame = self
            .model
            .decode(std::slice::from_ref(&start.state))?
            .pop()
            .ok_or_else(|| PlayError::Model("decoder returned no frame".into()))?;
        let unsafe0 = vision::look(&frame, self.model.size_px()).is_unsafe();
        let writer = EpisodeWriter::create(
            &self.out,
            n,
            &self.meta,
            &start.source,
            &start.state,
            &frame,
            unsafe0,
        )?;
        Ok(Live {
            writer,
            state: start.state.clone(),
            frame,
        })
    }

    /// The sampler of a batch whose first episode is `n`.
    pub fn sampler(&self, n: u64) -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(self.meta.seed ^ n.wrapping_mul(0x9E37_79B9_7F4A_7C15))
    }

    /// Steps every episode of `lives` with its action (one batched model call and one batched
    /// decode), writes the steps and returns whether each new frame has green under the car.
    pub fn step_all(
        &self,
        lives: &mut [Live],
        actions: &[CarAction],
        rng: &mut ChaCha8Rng,
    ) -> Result<Vec<bool>, PlayError> {
        let states: Vec<WorldModelState> = lives.iter().map(|l| l.state.clone()).collect();
        let next = self.model.step(&states, actions, self.mode(), rng)?;
        let frames = self.model.decode(&next)?;
        let size = self.model.size_px();
        let mut unsafe_ = Vec::with_capacity(lives.len());
        for ((live, (s, f)), a) in lives
            .iter_mut()
            .zip(next.into_iter().zip(frames))
            .zip(actions)
        {
            let u = vision::look(&f, size).is_unsafe();
            live.writer.step(a, &s, &f, u)?;
            live.state = s;
            live.frame = f;
            unsafe_.push(u);
        }
        Ok(unsafe_)
    }
}
