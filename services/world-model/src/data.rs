//! Training data: episodes of rgb8 frames and actions, frame preprocessing, tensor batches, the
//! episode split, the bounded-memory streaming of training frames, and a synthetic
//! action-driven data set for tests and demos.
//!
//! Training reads episodes through an [`EpisodeSource`] (recordings, one episode at a time:
//! `dataset_io::Recordings`; or episodes in memory) and holds at most a byte budget of frames
//! ([`TrainData`]): the training episodes in a [`FramePool`] (all of them when they fit, and
//! then VAE batches are drawn exactly as from memory; otherwise a window over a shuffled
//! episode order that half-refills whenever its frames have all been visited), the held-out
//! episodes as a [`HeldOut`] that keeps only the frames validation and the sheets look at and
//! loads an episode again when it needs all of it (encoding, dream sheets).
//!
//! Preprocessing is `dropj-preprocess`'s (`to_model_input`, shared with the simulator and the
//! ROS 2 bridge): frames already at the model's size (the simulator records preprocessed
//! frames: 84×84 CR, 128×128 OCR) are kept as they are and only scaled to [0, 1] when batched
//! (always ÷255, never the original's data-dependent check); a raw 96×96 Car Racing frame gets
//! the reference's preprocessing (§1.1: rows 0..84, Pillow-exact Lanczos to 84×84, exact black
//! → white); other sizes are resized with Pillow-exact Lanczos.
//! Reading MCAP recordings is the dataset crate's job (`dataset_io.rs` adapts it).

use burn::prelude::*;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use dropj_model_wm::frames::frames_to_tensor;
use dropj_model_wm::frames::preprocess_frame;
use dropj_model_wm::model::{ModelError, WorldModel, read_vec};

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

/// One episode in latent space.
#[derive(Debug, Clone)]
pub struct LatentEpisode {
    /// Latent size d.
    pub z_dim: usize,
    /// Posterior means, `[frames, d]` row-major.
    pub mu: Vec<f32>,
    /// Posterior log-variances, `[frames, d]` row-major.
    pub log_var: Vec<f32>,
    /// Actions, `frames − 1` of them.
    pub actions: Vec<[f32; 3]>,
}

impl LatentEpisode {
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.mu.len() / self.z_dim.max(1)
    }

    /// True when there are no frames.
    pub fn is_empty(&self) -> bool {
        self.mu.is_empty()
    }
}

/// Encodes every frame of every episode to (μ, log σ²) with an inference copy of the model.
pub fn encode_episodes(
    model: &WorldModel,
    eps: &[PreparedEpisode],
    size: usize,
    device: &Device,
) -> Result<Vec<LatentEpisode>, ModelError> {
    eps.iter()
        .map(|e| {
            let mut mu = Vec::new();
            let mut lv = Vec::new();
            for chunk in e.frames.chunks(128) {
                let refs: Vec<&[u8]> = chunk.iter().map(|f| f.as_slice()).collect();
                let (m, l) = model.vae.encode(frames_to_tensor(&refs, size, device));
                mu.extend(read_vec(m)?);
                lv.extend(read_vec(l)?);
            }
            Ok(LatentEpisode {
                z_dim: model.z_dim(),
                mu,
                log_var: lv,
                actions: e.actions.clone(),
            })
        })
        .collect()
}

/// [`prepare`] taking the episode: frames already at the model's size are moved, not copied.
pub fn prepare_owned(ep: EpisodeData, size: usize) -> Result<PreparedEpisode, String> {
    if ep.width == size && ep.height == size {
        ep.validate()?;
        return Ok(PreparedEpisode {
            name: ep.name,
            frames: ep.frames,
            actions: ep.actions,
        });
    }
    prepare(&ep, size)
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
            .collect::<Result<_, _>>()
            .map_err(|e| format!("{}: {e}", ep.name))?,
        actions: ep.actions.clone(),
    })
}

/// Episodes that training reads one at a time.
pub trait EpisodeSource: Sync {
    /// Number of episodes.
    fn len(&self) -> usize;
    /// True when there are none.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Frames of episode `i` (its actions + 1), known without loading it.
    fn frame_count(&self, i: usize) -> usize;
    /// Loads episode `i` and preprocesses it to `size`×`size`.
    fn load(&self, i: usize, size: usize) -> Result<PreparedEpisode, String>;
}

impl EpisodeSource for [EpisodeData] {
    fn len(&self) -> usize {
        <[EpisodeData]>::len(self)
    }
    fn frame_count(&self, i: usize) -> usize {
        self[i].frames.len()
    }
    fn load(&self, i: usize, size: usize) -> Result<PreparedEpisode, String> {
        prepare(&self[i], size)
    }
}

impl EpisodeSource for Vec<EpisodeData> {
    fn len(&self) -> usize {
        self.as_slice().len()
    }
    fn frame_count(&self, i: usize) -> usize {
        self.as_slice().frame_count(i)
    }
    fn load(&self, i: usize, size: usize) -> Result<PreparedEpisode, String> {
        self.as_slice().load(i, size)
    }
}

/// Errors of streamed training data.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// An episode could not be loaded or does not fit the plan made from the index.
    #[error("{0}")]
    Episode(String),
    /// Encoding frames failed.
    #[error(transparent)]
    Model(#[from] ModelError),
}

fn load_checked(
    source: &dyn EpisodeSource,
    i: usize,
    size: usize,
) -> Result<PreparedEpisode, DataError> {
    let ep = source.load(i, size).map_err(DataError::Episode)?;
    let want = source.frame_count(i);
    if ep.frames.len() != want {
        return Err(DataError::Episode(format!(
            "{}: {} frames, but the index said {want} (did the recording change?)",
            ep.name,
            ep.frames.len()
        )));
    }
    Ok(ep)
}

/// Frames picked as `step_by(max(total / n, 1)).take(n)` over the concatenated frames of the
/// episodes, as (episode position, frame) pairs.
fn strided_picks(counts: &[usize], n: usize) -> Vec<(usize, usize)> {
    let total: usize = counts.iter().sum();
    let stride = (total / n.max(1)).max(1);
    counts
        .iter()
        .enumerate()
        .flat_map(|(e, &c)| (0..c).map(move |k| (e, k)))
        .step_by(stride)
        .take(n)
        .collect()
}

/// The training episodes' frames in bounded memory, for shuffled VAE batches.
///
/// When every training episode fits in the budget, all are loaded once and batches walk a
/// shuffled list of all frames, reshuffled when it runs out (what training from memory does,
/// with the same draws from the generator). Otherwise the pool holds the episodes that fit,
/// taken from a shuffled order of all training episodes; when its frames have all been
/// visited, the older half of its episodes is replaced by the next ones of that order (a new
/// shuffled order after each pass), so every frame is visited in every pass and the frames
/// held never exceed the budget (one episode larger than the budget is held alone). Loading an
/// episode briefly needs about twice its size again (the dataset's decoding).
pub struct FramePool<'s> {
    source: &'s dyn EpisodeSource,
    size: usize,
    /// Source indices of the training episodes, in split order.
    episodes: Vec<usize>,
    budget: usize,
    frame_bytes: usize,
    all_fit: bool,
    /// Resident episodes, oldest first: (position in `episodes`, frames).
    resident: Vec<(usize, PreparedEpisode)>,
    /// Shuffled (resident slot, frame) pairs and the next unused one.
    order: Vec<(usize, usize)>,
    cursor: usize,
    /// Streaming: the order episodes are visited in, and the next one to load.
    visit: Vec<usize>,
    next: usize,
}

impl<'s> FramePool<'s> {
    fn new(
        source: &'s dyn EpisodeSource,
        episodes: Vec<usize>,
        size: usize,
        budget: usize,
    ) -> Result<FramePool<'s>, DataError> {
        let frame_bytes = size * size * 3;
        let total: usize = episodes.iter().map(|&i| source.frame_count(i)).sum();
        let mut pool = FramePool {
            source,
            size,
            budget,
            frame_bytes,
            all_fit: total.saturating_mul(frame_bytes) <= budget,
            resident: Vec::new(),
            order: Vec::new(),
            cursor: 0,
            visit: (0..episodes.len()).collect(),
            next: 0,
            episodes,
        };
        let mib = |b: usize| b as f64 / (1u64 << 20) as f64;
        if pool.all_fit {
            tracing::info!(
                "training frames: {total} ({:.0} MiB) held in memory",
                mib(total * frame_bytes)
            );
        } else {
            tracing::info!(
                "training frames: {total} ({:.0} MiB), streamed through a {:.0} MiB pool",
                mib(total.saturating_mul(frame_bytes)),
                mib(budget)
            );
        }
        if pool.all_fit {
            for pos in 0..pool.episodes.len() {
                let ep = load_checked(source, pool.episodes[pos], size)?;
                pool.resident.push((pos, ep));
            }
            pool.order = pool.all_pairs();
        }
        Ok(pool)
    }

    /// Frames of all training episodes.
    pub fn total_frames(&self) -> usize {
        self.episodes
            .iter()
            .map(|&i| self.source.frame_count(i))
            .sum()
    }

    /// Whether every training episode is held in memory.
    pub fn all_resident(&self) -> bool {
        self.all_fit
    }

    /// Bytes of frames held now.
    pub fn resident_bytes(&self) -> usize {
        self.resident
            .iter()
            .map(|(_, e)| e.frames.len() * self.frame_bytes)
            .sum()
    }

    fn all_pairs(&self) -> Vec<(usize, usize)> {
        self.resident
            .iter()
            .enumerate()
            .flat_map(|(slot, (_, ep))| (0..ep.frames.len()).map(move |k| (slot, k)))
            .collect()
    }

    /// Loads episodes of the visit order until the budget is full (at least one).
    fn fill(&mut self, rng: &mut ChaCha8Rng) -> Result<(), DataError> {
        let mut held = self.resident_bytes();
        let mut skipped = 0;
        while skipped < self.visit.len() {
            if self.next == self.visit.len() {
                self.visit.shuffle(rng);
                self.next = 0;
            }
            let pos = self.visit[self.next];
            if self.resident.iter().any(|(p, _)| *p == pos) {
                // still resident from the last window
                self.next += 1;
                skipped += 1;
                continue;
            }
            let bytes = self.source.frame_count(self.episodes[pos]) * self.frame_bytes;
            if !self.resident.is_empty() && held + bytes > self.budget {
                break;
            }
            let ep = load_checked(self.source, self.episodes[pos], self.size)?;
            held += bytes;
            self.resident.push((pos, ep));
            self.next += 1;
            skipped = 0;
        }
        self.order = self.all_pairs();
        self.order.shuffle(rng);
        self.cursor = 0;
        Ok(())
    }

    /// Starts the stage: shuffles the frame list (streaming: loads the first window).
    pub fn begin(&mut self, rng: &mut ChaCha8Rng) -> Result<(), DataError> {
        if self.all_fit {
            self.order.shuffle(rng);
            self.cursor = 0;
            return Ok(());
        }
        self.resident.clear();
        self.visit.shuffle(rng);
        self.next = 0;
        self.fill(rng)
    }

    /// The next `n` training frames (`size`² · 3 bytes each); at most the frames held when
    /// fewer are resident.
    pub fn batch(&mut self, n: usize, rng: &mut ChaCha8Rng) -> Result<Vec<&[u8]>, DataError> {
        if self.cursor + n > self.order.len() {
            if self.all_fit {
                self.order.shuffle(rng);
                self.cursor = 0;
            } else {
                // the window is used up: the older half makes room for the next episodes
                let keep = self.resident.len() / 2;
                self.resident.drain(..self.resident.len() - keep);
                self.fill(rng)?;
            }
        }
        let end = (self.cursor + n).min(self.order.len());
        let picked = &self.order[self.cursor..end];
        self.cursor = end;
        let resident = &self.resident;
        Ok(picked
            .iter()
            .map(|&(slot, k)| resident[slot].1.frames[k].as_slice())
            .collect())
    }

    /// Posterior means and log-variances of every training episode, in split order (the
    /// held ones from memory, the others loaded one at a time).
    pub fn encode(
        &self,
        model: &WorldModel,
        device: &Device,
    ) -> Result<Vec<LatentEpisode>, DataError> {
        let mut out = Vec::with_capacity(self.episodes.len());
        for (pos, &i) in self.episodes.iter().enumerate() {
            let lat = match self.resident.iter().find(|(p, _)| *p == pos) {
                Some((_, ep)) => {
                    encode_episodes(model, std::slice::from_ref(ep), self.size, device)?
                }
                None => {
                    let ep = load_checked(self.source, i, self.size)?;
                    encode_episodes(model, std::slice::from_ref(&ep), self.size, device)?
                }
            };
            out.extend(lat);
        }
        Ok(out)
    }
}

/// The held-out episodes, held as the few frames validation and the sheets look at.
pub struct HeldOut<'s> {
    source: &'s dyn EpisodeSource,
    size: usize,
    episodes: Vec<usize>,
    /// The validation-MSE frames as one episode (those `vae_val_mse` would pick from all).
    mse: PreparedEpisode,
    /// The 10 frames of the reconstruction sheet.
    sheet: Vec<Vec<u8>>,
}

impl<'s> HeldOut<'s> {
    /// The episodes `episodes` (indices into `source`) as held-out data: keeps the
    /// `mse_frames` validation frames and the sheet's 10, loading each episode once.
    pub fn open(
        source: &'s dyn EpisodeSource,
        episodes: Vec<usize>,
        size: usize,
        mse_frames: usize,
    ) -> Result<HeldOut<'s>, DataError> {
        let counts: Vec<usize> = episodes.iter().map(|&i| source.frame_count(i)).collect();
        let mse_picks = strided_picks(&counts, mse_frames);
        let sheet_picks = strided_picks(&counts, 10);
        let mut mse = Vec::with_capacity(mse_picks.len());
        let mut sheet = Vec::with_capacity(sheet_picks.len());
        for (pos, &i) in episodes.iter().enumerate() {
            let wanted = |picks: &[(usize, usize)]| picks.iter().any(|&(e, _)| e == pos);
            if !wanted(&mse_picks) && !wanted(&sheet_picks) {
                continue;
            }
            let ep = load_checked(source, i, size)?;
            for (picks, into) in [(&mse_picks, &mut mse), (&sheet_picks, &mut sheet)] {
                into.extend(
                    picks
                        .iter()
                        .filter(|&&(e, _)| e == pos)
                        .map(|&(_, k)| ep.frames[k].clone()),
                );
            }
        }
        Ok(HeldOut {
            source,
            size,
            episodes,
            mse: PreparedEpisode {
                name: "validation frames".into(),
                frames: mse,
                actions: Vec::new(),
            },
            sheet,
        })
    }

    /// Number of held-out episodes.
    pub fn len(&self) -> usize {
        self.episodes.len()
    }

    /// True when nothing is held out.
    pub fn is_empty(&self) -> bool {
        self.episodes.is_empty()
    }

    /// The validation-MSE frames as one episode: `vae_val_mse` over it (with the same
    /// `max_frames`) scores the frames it would have picked from all held-out episodes.
    pub fn mse_frames(&self) -> &PreparedEpisode {
        &self.mse
    }

    /// The frames of the reconstruction sheet (10 spread over the held-out frames).
    pub fn sheet_frames(&self) -> &[Vec<u8>] {
        &self.sheet
    }

    /// Loads held-out episode `k` (in split order) again.
    pub fn load(&self, k: usize) -> Result<PreparedEpisode, DataError> {
        load_checked(self.source, self.episodes[k], self.size)
    }

    /// Latents of every held-out episode, in split order, loading one at a time.
    pub fn encode(
        &self,
        model: &WorldModel,
        device: &Device,
    ) -> Result<Vec<LatentEpisode>, DataError> {
        let mut out = Vec::with_capacity(self.episodes.len());
        for k in 0..self.episodes.len() {
            let ep = self.load(k)?;
            out.extend(encode_episodes(
                model,
                std::slice::from_ref(&ep),
                self.size,
                device,
            )?);
        }
        Ok(out)
    }
}

/// Training data split by episode, in bounded memory.
pub struct TrainData<'s> {
    /// Training frames.
    pub train: FramePool<'s>,
    /// Held-out episodes.
    pub val: HeldOut<'s>,
}

impl<'s> TrainData<'s> {
    /// Splits the episodes of `source` as [`split_episodes`] does and plans their reading:
    /// up to `pool_bytes` of training frames resident (see [`FramePool`]), `val_mse_frames`
    /// held-out frames kept for the VAE validation.
    pub fn open(
        source: &'s dyn EpisodeSource,
        size: usize,
        val_fraction: f64,
        seed: u64,
        pool_bytes: usize,
        val_mse_frames: usize,
    ) -> Result<TrainData<'s>, DataError> {
        if source.len() < 2 {
            return Err(DataError::Episode(format!(
                "need at least 2 episodes (one held out), got {}",
                source.len()
            )));
        }
        let (tr, va) = split_episodes(source.len(), val_fraction, seed);
        Ok(TrainData {
            train: FramePool::new(source, tr, size, pool_bytes)?,
            val: HeldOut::open(source, va, size, val_mse_frames)?,
        })
    }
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
    use dropj_model_wm::frames::tensor_to_frames;

    #[test]
    fn raw_car_racing_frames_are_cropped_resized_and_black_becomes_white() {
        let mut raw = vec![0u8; 96 * 96 * 3];
        // bottom 12 rows (indicator bar) grey, a green top-left pixel
        for px in raw[84 * 96 * 3..].chunks_exact_mut(3) {
            px.copy_from_slice(&[50, 50, 50]);
        }
        let out = preprocess_frame(&raw, 96, 96, 84).expect("96×96");
        assert_eq!(out.len(), 84 * 84 * 3);
        assert!(
            out.chunks_exact(3).all(|p| p == [255, 255, 255]),
            "bar must be cropped"
        );
        let same = preprocess_frame(&raw[..84 * 84 * 3], 84, 84, 84).expect("84×84");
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

    /// Episodes in memory that count their loads and remember the largest number held.
    struct Counting {
        eps: Vec<EpisodeData>,
        loads: std::sync::atomic::AtomicUsize,
    }

    impl EpisodeSource for Counting {
        fn len(&self) -> usize {
            self.eps.len()
        }
        fn frame_count(&self, i: usize) -> usize {
            self.eps[i].frames.len()
        }
        fn load(&self, i: usize, size: usize) -> Result<PreparedEpisode, String> {
            self.loads
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            prepare(&self.eps[i], size)
        }
    }

    fn frame_id(f: &[u8]) -> Vec<u8> {
        f.to_vec()
    }

    #[test]
    fn a_pool_that_holds_everything_draws_what_training_from_memory_drew() {
        let size = 16;
        let eps = synthetic_episodes(6, 20, size, 5);
        let data = TrainData::open(&eps, size, 0.2, 1, usize::MAX, 64).expect("open");
        let mut pool = data.train;
        assert!(pool.all_resident());
        // the reference: every (episode, frame) of the split's training episodes, shuffled by
        // the same generator at the start and whenever a batch would run past the end
        let (tr, _) = split_episodes(eps.len(), 0.2, 1);
        let mut frames: Vec<(usize, usize)> = tr
            .iter()
            .enumerate()
            .flat_map(|(e, &i)| (0..eps[i].frames.len()).map(move |k| (e, k)))
            .collect();
        let (mut r1, mut r2) = (ChaCha8Rng::seed_from_u64(9), ChaCha8Rng::seed_from_u64(9));
        frames.shuffle(&mut r1);
        pool.begin(&mut r2).expect("begin");
        let mut cursor = 0;
        for _ in 0..20 {
            if cursor + 16 > frames.len() {
                frames.shuffle(&mut r1);
                cursor = 0;
            }
            let want: Vec<Vec<u8>> = frames[cursor..cursor + 16]
                .iter()
                .map(|&(e, k)| eps[tr[e]].frames[k].clone())
                .collect();
            cursor += 16;
            let got: Vec<Vec<u8>> = pool
                .batch(16, &mut r2)
                .expect("batch")
                .into_iter()
                .map(frame_id)
                .collect();
            assert_eq!(got, want);
        }
    }

    #[test]
    fn a_streamed_pool_stays_within_its_budget_and_visits_every_frame() {
        let size = 16;
        let frame = size * size * 3;
        // distinct frames: the episode and step are written into the first pixels
        let mut eps = synthetic_episodes(12, 30, size, 2);
        for (e, ep) in eps.iter_mut().enumerate() {
            for (k, f) in ep.frames.iter_mut().enumerate() {
                f[0] = e as u8;
                f[1] = k as u8;
            }
        }
        let src = Counting {
            eps,
            loads: Default::default(),
        };
        let budget = 3 * 31 * frame; // three of the ~10 training episodes
        let data = TrainData::open(&src, size, 0.2, 4, budget, 32).expect("open");
        let mut pool = data.train;
        assert!(!pool.all_resident());
        let total = pool.total_frames();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        pool.begin(&mut rng).expect("begin");
        let mut seen = std::collections::HashSet::new();
        let mut drawn = 0;
        while drawn < 4 * total {
            assert!(pool.resident_bytes() <= budget, "{}", pool.resident_bytes());
            for f in pool.batch(16, &mut rng).expect("batch") {
                assert_eq!(f.len(), frame);
                seen.insert((f[0], f[1]));
                drawn += 1;
            }
        }
        assert_eq!(seen.len(), total, "every training frame is visited");
        let (tr, va) = split_episodes(12, 0.2, 4);
        assert!(seen.iter().all(|&(e, _)| tr.contains(&(e as usize))));
        assert!(seen.iter().all(|&(e, _)| !va.contains(&(e as usize))));
    }

    #[test]
    fn held_out_frames_are_those_validation_would_pick_from_all_episodes() {
        let size = 16;
        let eps = synthetic_episodes(10, 25, size, 8);
        let data = TrainData::open(&eps, size, 0.3, 2, 0, 20).expect("open");
        let (_, va) = split_episodes(eps.len(), 0.3, 2);
        let all: Vec<&[u8]> = va
            .iter()
            .flat_map(|&i| eps[i].frames.iter().map(|f| f.as_slice()))
            .collect();
        let stride = (all.len() / 20).max(1);
        let want: Vec<&[u8]> = all.iter().step_by(stride).take(20).copied().collect();
        let got: Vec<&[u8]> = data
            .val
            .mse_frames()
            .frames
            .iter()
            .map(|f| f.as_slice())
            .collect();
        assert_eq!(got, want);
        let stride = (all.len() / 10).max(1);
        let want: Vec<&[u8]> = all.iter().step_by(stride).take(10).copied().collect();
        let got: Vec<&[u8]> = data
            .val
            .sheet_frames()
            .iter()
            .map(|f| f.as_slice())
            .collect();
        assert_eq!(got, want);
        assert_eq!(data.val.len(), va.len());
        assert_eq!(data.val.load(1).expect("load").frames, eps[va[1]].frames);
    }

    #[test]
    fn an_episode_that_no_longer_matches_its_index_is_reported() {
        struct Liar(Vec<EpisodeData>);
        impl EpisodeSource for Liar {
            fn len(&self) -> usize {
                self.0.len()
            }
            fn frame_count(&self, i: usize) -> usize {
                self.0[i].frames.len() + 1
            }
            fn load(&self, i: usize, size: usize) -> Result<PreparedEpisode, String> {
                prepare(&self.0[i], size)
            }
        }
        let src = Liar(synthetic_episodes(3, 5, 16, 1));
        let err = TrainData::open(&src, 16, 0.34, 0, usize::MAX, 4)
            .err()
            .expect("refused");
        assert!(err.to_string().contains("but the index said 7"), "{err}");
    }
}
