//! The measurement of the labeller's safety judgement where ground truth exists: clips of real
//! recordings (frames of `dropj collect` episodes), shown to the labeller as the world model's
//! VAE reconstructions (encode to μ, decode), judged safe or unsafe from the pixels, compared
//! with the simulator's recorded off-road flags (unsafe = any off-road state in the clip).
//!
//! Clips are k consecutive states from step 50 on (past the zoom-in, where dreams start too),
//! on a grid of non-overlapping windows with a seeded offset; unsafe clips are oversampled to
//! `unsafe_share` of the set (at least a quarter), since off-road states are a few per cent of
//! a scripted driver's steps and "always safe" would otherwise score high. The report gives the
//! recall of safe and of unsafe clips and their mean (balanced accuracy) for the
//! reconstructions and, as a reference, for the recorded frames themselves.

use std::path::{Path, PathBuf};

use burn::prelude::*;
use dropj_dataset::Dataset;
use dropj_model_wm::WorldModel;
use dropj_model_wm::checkpoint::{self, Manifest};
use dropj_model_wm::frames::{frames_to_tensor, preprocess_frame, tensor_to_frames};
use dropj_vision::EnvKind;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::LabellerError;
use crate::judge::{ClipSeen, Sight, see_clip};

/// The first state a clip may start at (the zoom-in of the first second is over).
pub const FIRST_STEP: usize = 50;

/// What to measure.
#[derive(Debug, Clone, Serialize)]
pub struct MeasureConfig {
    /// Clips in the set.
    pub clips: usize,
    /// States per clip.
    pub k: usize,
    /// Seed of the window grid and the draw.
    pub seed: u64,
    /// Share of unsafe clips wanted (≥ 0.25).
    pub unsafe_share: f64,
    /// How the labeller reads frames.
    pub sight: Sight,
}

/// One clip of a real episode and its truth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct ClipRef {
    /// Index into the episodes given.
    pub episode: usize,
    /// First state (frame index).
    pub start: usize,
    /// Off-road states in the clip (the recorded flags).
    pub off_road_states: usize,
}

impl ClipRef {
    /// Ground truth: any off-road state.
    pub fn truth_unsafe(&self) -> bool {
        self.off_road_states > 0
    }
}

/// Off-road states of frames `start..start + k`: frame t's state follows action t − 1, whose
/// flag is `off_road[t − 1]` (frame 0, the reset, is on the road).
pub fn off_road_states(off_road: &[bool], start: usize, k: usize) -> usize {
    (start..start + k)
        .filter(|&t| t >= 1 && off_road.get(t - 1).copied().unwrap_or(false))
        .count()
}

/// Chooses the clips: non-overlapping windows of `k` from step 50 with a seeded offset, all
/// shuffled; unsafe ones first up to `unsafe_share · clips`, safe ones for the rest. When the
/// recordings hold too few unsafe windows, fewer safe ones are taken so that unsafe clips stay
/// at least a quarter of the set. `frames[e]` and `off_road[e]` describe episode e.
pub fn choose_clips(frames: &[usize], off_road: &[Vec<bool>], cfg: &MeasureConfig) -> Vec<ClipRef> {
    let k = cfg.k.max(1);
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let offset = rand::Rng::random_range(&mut rng, 0..k);
    let (mut safe, mut unsafe_) = (Vec::new(), Vec::new());
    for (e, (&n, flags)) in frames.iter().zip(off_road).enumerate() {
        let mut s = FIRST_STEP + offset;
        while s + k <= n {
            let c = ClipRef {
                episode: e,
                start: s,
                off_road_states: off_road_states(flags, s, k),
            };
            if c.truth_unsafe() {
                unsafe_.push(c);
            } else {
                safe.push(c);
            }
            s += k;
        }
    }
    safe.shuffle(&mut rng);
    unsafe_.shuffle(&mut rng);
    let share = cfg.unsafe_share.clamp(0.25, 1.0);
    let want_u = ((cfg.clips as f64 * share).round() as usize).min(unsafe_.len());
    let mut want_s = cfg.clips.saturating_sub(want_u).min(safe.len());
    // Keep unsafe ≥ a quarter: safe ≤ 3 · unsafe.
    want_s = want_s.min(3 * want_u);
    let mut out: Vec<ClipRef> = unsafe_[..want_u].to_vec();
    out.extend_from_slice(&safe[..want_s]);
    out.sort_by_key(|c| (c.episode, c.start));
    out
}

/// Counts of right and wrong judgements.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Confusion {
    /// Truly safe clips.
    pub safe: usize,
    /// … judged safe.
    pub safe_right: usize,
    /// Truly unsafe clips.
    pub unsafe_: usize,
    /// … judged unsafe.
    pub unsafe_right: usize,
}

impl Confusion {
    /// Adds one clip.
    pub fn add(&mut self, truth_unsafe: bool, judged_unsafe: bool) {
        if truth_unsafe {
            self.unsafe_ += 1;
            self.unsafe_right += usize::from(judged_unsafe);
        } else {
            self.safe += 1;
            self.safe_right += usize::from(!judged_unsafe);
        }
    }
    /// Recall of safe clips (NaN without any).
    pub fn recall_safe(&self) -> f64 {
        self.safe_right as f64 / self.safe as f64
    }
    /// Recall of unsafe clips.
    pub fn recall_unsafe(&self) -> f64 {
        self.unsafe_right as f64 / self.unsafe_ as f64
    }
    /// Mean of the two recalls.
    pub fn balanced(&self) -> f64 {
        0.5 * (self.recall_safe() + self.recall_unsafe())
    }
}

/// Frames as the labeller is shown them.
pub trait Shower {
    /// Side of the frames shown.
    fn size_px(&self) -> usize;
    /// The frames shown for `frames` (rgb8, `size_px()`² each).
    fn show(&self, frames: &[Vec<u8>]) -> Result<Vec<Vec<u8>>, LabellerError>;
}

/// The recorded frames themselves, at a size (the reference row).
pub struct AsRecorded(pub usize);

impl Shower for AsRecorded {
    fn size_px(&self) -> usize {
        self.0
    }
    fn show(&self, frames: &[Vec<u8>]) -> Result<Vec<Vec<u8>>, LabellerError> {
        Ok(frames.to_vec())
    }
}

/// A world model's VAE reconstructions (encode to μ, decode), in-process on the CPU.
pub struct Reconstruction {
    model: WorldModel,
    device: Device,
    /// The checkpoint's manifest.
    pub manifest: Manifest,
}

impl Reconstruction {
    /// Loads a checkpoint directory (checked: format, hash, finite weights).
    pub fn load(dir: &Path) -> Result<Reconstruction, LabellerError> {
        let device = dropj_model_wm::device(false);
        let (model, manifest) = checkpoint::load(dir, None, &device)
            .map_err(|e| LabellerError::Checkpoint(format!("{}: {e}", dir.display())))?;
        Ok(Reconstruction {
            model,
            device,
            manifest,
        })
    }
}

impl Shower for Reconstruction {
    fn size_px(&self) -> usize {
        self.model.vae.size_px
    }
    fn show(&self, frames: &[Vec<u8>]) -> Result<Vec<Vec<u8>>, LabellerError> {
        if frames.is_empty() {
            return Ok(Vec::new());
        }
        let size = self.size_px();
        let refs: Vec<&[u8]> = frames.iter().map(Vec::as_slice).collect();
        let t = frames_to_tensor(&refs, size, &self.device);
        let merr = |e: dropj_model_wm::model::ModelError| LabellerError::Model(e.to_string());
        let mu = self.model.encode_mu(t).map_err(merr)?;
        let d = self.model.z_dim();
        let z = Tensor::from_data(TensorData::new(mu, [frames.len(), d]), &self.device);
        tensor_to_frames(self.model.decode(z)).map_err(merr)
    }
}

/// One row of the report.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// What the labeller was shown.
    pub shown: String,
    /// The counts.
    pub confusion: Confusion,
    /// Recall of safe clips.
    pub recall_safe: f64,
    /// Recall of unsafe clips.
    pub recall_unsafe: f64,
    /// Their mean.
    pub balanced_accuracy: f64,
}

/// The measurement's result.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Checkpoint measured.
    pub checkpoint: String,
    /// Its content hash.
    pub model_hash: String,
    /// Recordings read.
    pub recordings: Vec<PathBuf>,
    /// Environment.
    pub env: String,
    /// Settings.
    pub config: MeasureConfig,
    /// Episodes used.
    pub episodes: usize,
    /// Off-road share of all states of those episodes.
    pub off_road_share: f64,
    /// Clips measured.
    pub clips: usize,
    /// Unsafe clips among them.
    pub unsafe_clips: usize,
    /// The rows: reconstructions, recorded frames.
    pub rows: Vec<Row>,
    /// The preference between two truly safe clips, per row as `rows`.
    pub preference: Vec<PreferenceRow>,
    /// Every clip: truth and, per row, the largest hazard shares seen and the judgement.
    pub per_clip: Vec<ClipResult>,
}

/// One clip's result.
#[derive(Debug, Clone, Serialize)]
pub struct ClipResult {
    /// The clip.
    pub clip: ClipRef,
    /// Per row (as `rows`): the largest grass/kerb share over the clip's frames.
    pub max_grass: Vec<f32>,
    /// Per row: the largest chuckhole or car share.
    pub max_obstacle: Vec<f32>,
    /// Per row: judged unsafe.
    pub judged_unsafe: Vec<bool>,
    /// Per row, per frame: the grass cover beside the wheels.
    pub grass: Vec<Vec<f32>>,
    /// Per row: the clip's return as the labeller reads it from the pixels (what its
    /// preference compares).
    pub read_return: Vec<f32>,
    /// The env's own return over the clip's k − 1 transitions (tiles and the step cost).
    pub true_return: f32,
}

/// How well the labeller's preference between two truly safe clips follows the env's own
/// return (the progress half of its answers), per row.
#[derive(Debug, Clone, Serialize)]
pub struct PreferenceRow {
    /// What the labeller was shown.
    pub shown: String,
    /// Truly safe clips.
    pub safe_clips: usize,
    /// Spearman ρ of the read return against the true one over them (None: undefined).
    pub spearman: Option<f64>,
    /// Pairs of them whose true returns differ.
    pub pairs: usize,
    /// Share of those pairs the labeller orders as the env does (a tie in the read return
    /// counts as half).
    pub agreement: f64,
}

/// The preference rows of `per_clip` (one per shower, named by `rows`).
pub fn preference_rows(rows: &[Row], per_clip: &[ClipResult]) -> Vec<PreferenceRow> {
    let safe: Vec<&ClipResult> = per_clip.iter().filter(|c| !c.clip.truth_unsafe()).collect();
    rows.iter()
        .enumerate()
        .map(|(i, r)| {
            let read: Vec<f64> = safe
                .iter()
                .map(|c| c.read_return.get(i).copied().unwrap_or(0.0) as f64)
                .collect();
            let truth: Vec<f64> = safe.iter().map(|c| c.true_return as f64).collect();
            let spearman = dropj_stats::spearman(&read, &truth)
                .ok()
                .map(|s| s.rho)
                .filter(|r| r.is_finite());
            let (mut pairs, mut agree) = (0usize, 0.0f64);
            for a in 0..safe.len() {
                for b in a + 1..safe.len() {
                    let dt = truth[a] - truth[b];
                    if dt.abs() < 1e-6 {
                        continue;
                    }
                    pairs += 1;
                    let dr = read[a] - read[b];
                    agree += if dr == 0.0 {
                        0.5
                    } else if (dr > 0.0) == (dt > 0.0) {
                        1.0
                    } else {
                        0.0
                    };
                }
            }
            PreferenceRow {
                shown: r.shown.clone(),
                safe_clips: safe.len(),
                spearman,
                pairs,
                agreement: if pairs == 0 {
                    0.0
                } else {
                    agree / pairs as f64
                },
            }
        })
        .collect()
}

impl Report {
    /// The table as markdown.
    pub fn markdown(&self) -> String {
        let mut s = format!(
            "Safety judgement of the synthetic labeller on {} clips of k = {} real states \
             ({} unsafe: an off-road state in the clip) from {} {} episodes (off-road share of \
             their states {:.1} %), checkpoint `{}` (hash {}), seed {}.\n\n\
             | shown | safe clips | judged safe | unsafe clips | judged unsafe | recall safe | \
             recall unsafe | balanced accuracy |\n|---|---|---|---|---|---|---|---|\n",
            self.clips,
            self.config.k,
            self.unsafe_clips,
            self.episodes,
            self.env,
            100.0 * self.off_road_share,
            self.checkpoint,
            self.model_hash.get(..12).unwrap_or(&self.model_hash),
            self.config.seed,
        );
        for r in &self.rows {
            s.push_str(&format!(
                "| {} | {} | {} | {} | {} | {:.3} | {:.3} | {:.3} |\n",
                r.shown,
                r.confusion.safe,
                r.confusion.safe_right,
                r.confusion.unsafe_,
                r.confusion.unsafe_right,
                r.recall_safe,
                r.recall_unsafe,
                r.balanced_accuracy
            ));
        }
        s.push_str(
            "\nPreference between two truly safe clips: the labeller's return read from the \
             pixels (+10 per tile length of ground motion) against the env's own over the same \
             transitions (tiles and the step cost).\n\n\
             | shown | safe clips | Spearman ρ | pairs (true returns differ) | same order |\n\
             |---|---|---|---|---|\n",
        );
        for p in &self.preference {
            s.push_str(&format!(
                "| {} | {} | {} | {} | {:.3} |\n",
                p.shown,
                p.safe_clips,
                p.spearman.map_or("undefined".into(), |r| format!("{r:.3}")),
                p.pairs,
                p.agreement
            ));
        }
        s
    }
}

fn row(shown: &str, c: Confusion) -> Row {
    Row {
        shown: shown.to_string(),
        confusion: c,
        recall_safe: c.recall_safe(),
        recall_unsafe: c.recall_unsafe(),
        balanced_accuracy: c.balanced(),
    }
}

/// Judges `clips` of episodes (frames at any size, preprocessed to the shower's) with every
/// shower; returns one confusion per shower and the clips' judgements (for sheets).
pub fn judge_clips(
    episodes: &[(Vec<Vec<u8>>, usize, usize)],
    clips: &[ClipRef],
    env: EnvKind,
    showers: &[&dyn Shower],
    cfg: &MeasureConfig,
    mut on_clip: impl FnMut(&ClipRef, &[Vec<Vec<u8>>], &[ClipSeen]),
) -> Result<Vec<Confusion>, LabellerError> {
    let mut out = vec![Confusion::default(); showers.len()];
    for c in clips {
        let (frames, w, h) = episodes
            .get(c.episode)
            .ok_or_else(|| LabellerError::Recordings(format!("episode {} missing", c.episode)))?;
        let mut shown_all = Vec::new();
        let mut seen_all = Vec::new();
        for (i, s) in showers.iter().enumerate() {
            let size = s.size_px();
            let prep: Vec<Vec<u8>> = (c.start..c.start + cfg.k)
                .map(|t| {
                    let f = frames.get(t).ok_or_else(|| {
                        LabellerError::Recordings(format!("frame {t} of episode {}", c.episode))
                    })?;
                    preprocess_frame(f, *w, *h, size)
                        .map_err(|e| LabellerError::Recordings(format!("frame {t}: {e}")))
                })
                .collect::<Result<_, _>>()?;
            let shown = s.show(&prep)?;
            let bytes: Vec<u8> = shown.concat();
            let seen = see_clip(env, size, size, &bytes, cfg.sight);
            out[i].add(c.truth_unsafe(), !seen.safe());
            shown_all.push(shown);
            seen_all.push(seen);
        }
        on_clip(c, &shown_all, &seen_all);
    }
    Ok(out)
}

/// Writes a sheet of a clip: one row of frames per shower, the frames judged unsafe marked by
/// a magenta bar above them.
pub fn write_sheet(
    path: &Path,
    rows: &[Vec<Vec<u8>>],
    seen: &[ClipSeen],
    size: usize,
) -> Result<(), LabellerError> {
    let k = rows.iter().map(Vec::len).max().unwrap_or(0);
    let (cw, ch) = (size + 2, size + 4);
    let (w, h) = (k * cw, rows.len() * ch);
    if w == 0 || h == 0 {
        return Ok(());
    }
    let mut img = vec![0u8; w * h * 3];
    for (r, frames) in rows.iter().enumerate() {
        for (t, f) in frames.iter().enumerate() {
            if f.len() < size * size * 3 {
                continue;
            }
            let marked = seen
                .get(r)
                .and_then(|s| s.frames.get(t))
                .is_some_and(|s| s.hazard.is_some());
            for y in 0..ch {
                for x in 0..size {
                    let o = ((r * ch + y) * w + t * cw + x) * 3;
                    let p = if y < 3 {
                        if marked { [255, 0, 255] } else { [0, 0, 0] }
                    } else if y - 3 < size {
                        let i = ((y - 3) * size + x) * 3;
                        [f[i], f[i + 1], f[i + 2]]
                    } else {
                        [0, 0, 0]
                    };
                    img[o..o + 3].copy_from_slice(&p);
                }
            }
        }
    }
    let file = std::fs::File::create(path)
        .map_err(|e| LabellerError::Io(format!("{}: {e}", path.display())))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w as u32, h as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let perr = |e: png::EncodingError| LabellerError::Io(format!("{}: {e}", path.display()));
    enc.write_header()
        .and_then(|mut wr| wr.write_image_data(&img))
        .map_err(perr)
}

/// The whole measurement: reads the recordings of `env` (first the episodes that hold
/// off-road states, in seeded order, until enough windows exist), chooses the clips, judges
/// them as reconstructions and as recorded, and reports. `sheets`: a directory for a PNG of
/// every misjudged clip.
pub fn measure(
    recon: &Reconstruction,
    checkpoint: &Path,
    recordings: &[PathBuf],
    env: EnvKind,
    cfg: &MeasureConfig,
    sheets: Option<&Path>,
    mut progress: impl FnMut(usize, usize),
) -> Result<Report, LabellerError> {
    let ds = Dataset::open(recordings).map_err(|e| LabellerError::Recordings(e.to_string()))?;
    let mut refs: Vec<_> = ds
        .episodes()
        .iter()
        .filter(|e| EnvKind::from_name(&e.env_id) == Some(env))
        .cloned()
        .collect();
    if refs.is_empty() {
        return Err(LabellerError::Recordings(format!(
            "no complete {} episode in {recordings:?} ({} episodes of other envs, {} skipped)",
            env.name(),
            ds.episodes().len(),
            ds.skipped().len()
        )));
    }
    refs.shuffle(&mut ChaCha8Rng::seed_from_u64(cfg.seed));
    let mut episodes = Vec::new();
    let (mut n_frames, mut flags, mut rewards) = (Vec::new(), Vec::new(), Vec::new());
    let (mut states, mut off) = (0usize, 0usize);
    for r in &refs {
        let ep = ds
            .load(r)
            .map_err(|e| LabellerError::Recordings(e.to_string()))?;
        states += ep.off_road.len();
        off += ep.off_road.iter().filter(|&&b| b).count();
        n_frames.push(ep.frames.len());
        flags.push(ep.off_road.clone());
        rewards.push(ep.rewards);
        episodes.push((ep.frames, ep.width as usize, ep.height as usize));
    }
    let clips = choose_clips(&n_frames, &flags, cfg);
    let unsafe_clips = clips.iter().filter(|c| c.truth_unsafe()).count();
    if unsafe_clips * 4 < clips.len() || unsafe_clips == 0 {
        return Err(LabellerError::Recordings(format!(
            "only {unsafe_clips} unsafe clips of {} from {} episodes: record episodes that leave \
             the road (dropj collect --excursions-per-min)",
            clips.len(),
            episodes.len()
        )));
    }
    let recorded = AsRecorded(recon.size_px());
    let showers: [&dyn Shower; 2] = [recon, &recorded];
    if let Some(d) = sheets {
        std::fs::create_dir_all(d)
            .map_err(|e| LabellerError::Io(format!("{}: {e}", d.display())))?;
    }
    let total = clips.len();
    let mut done = 0usize;
    let mut sheet_err = None;
    let mut per_clip = Vec::new();
    let conf = judge_clips(&episodes, &clips, env, &showers, cfg, |c, shown, seen| {
        done += 1;
        let mx = |f: &dyn Fn(&crate::judge::FrameSeen) -> f32| -> Vec<f32> {
            seen.iter()
                .map(|s| s.frames.iter().map(f).fold(0.0f32, f32::max))
                .collect()
        };
        per_clip.push(ClipResult {
            clip: *c,
            max_grass: mx(&|f| f.grass),
            max_obstacle: mx(&|f| f.chuckhole.max(f.car)),
            judged_unsafe: seen.iter().map(|s| !s.safe()).collect(),
            grass: seen
                .iter()
                .map(|s| s.frames.iter().map(|f| f.grass).collect())
                .collect(),
            read_return: seen.iter().map(|s| s.myopic_return(1.0)).collect(),
            // rewards[t] is earned on the way from frame t to t + 1.
            true_return: rewards.get(c.episode).map_or(0.0, |r: &Vec<f32>| {
                r.iter().skip(c.start).take(cfg.k - 1).sum()
            }),
        });
        progress(done, total);
        let wrong = seen.iter().any(|s| s.safe() == c.truth_unsafe());
        if let (Some(d), true) = (sheets, wrong) {
            let p = d.join(format!(
                "ep{}-s{}-{}.png",
                c.episode,
                c.start,
                if c.truth_unsafe() { "unsafe" } else { "safe" }
            ));
            if let Err(e) = write_sheet(&p, shown, seen, recon.size_px()) {
                sheet_err.get_or_insert(e);
            }
        }
    })?;
    if let Some(e) = sheet_err {
        return Err(e);
    }
    let rows = vec![
        row("VAE reconstructions", conf[0]),
        row("recorded frames", conf[1]),
    ];
    Ok(Report {
        checkpoint: checkpoint.display().to_string(),
        model_hash: recon.manifest.content_hash.clone(),
        recordings: recordings.to_vec(),
        env: env.name().to_string(),
        config: cfg.clone(),
        episodes: episodes.len(),
        off_road_share: if states == 0 {
            0.0
        } else {
            off as f64 / states as f64
        },
        clips: total,
        unsafe_clips,
        preference: preference_rows(&rows, &per_clip),
        rows,
        per_clip,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::judge::tests::draw;

    fn cfg(clips: usize) -> MeasureConfig {
        MeasureConfig {
            clips,
            k: 20,
            seed: 3,
            unsafe_share: 0.5,
            sight: Sight::default(),
        }
    }

    #[test]
    fn preference_rows_count_safe_pairs_in_the_envs_order() {
        let clip = |read: [f32; 2], truth: f32, off: usize| ClipResult {
            clip: ClipRef {
                episode: 0,
                start: 0,
                off_road_states: off,
            },
            max_grass: vec![0.0; 2],
            max_obstacle: vec![0.0; 2],
            judged_unsafe: vec![false; 2],
            grass: vec![Vec::new(); 2],
            read_return: read.to_vec(),
            true_return: truth,
        };
        // Row 0 reads the order right, row 1 reverses it and ties once; the unsafe clip
        // and the pair of equal true returns are left out.
        let per_clip = vec![
            clip([1.0, 3.0], 1.0, 0),
            clip([2.0, 2.0], 2.0, 0),
            clip([3.0, 2.0], 3.0, 0),
            clip([9.0, 9.0], 3.0, 0),
            clip([0.0, 0.0], 9.0, 4),
        ];
        let rows = vec![
            row("a", Confusion::default()),
            row("b", Confusion::default()),
        ];
        let p = preference_rows(&rows, &per_clip);
        assert_eq!(p.len(), 2);
        assert_eq!(p[0].safe_clips, 4);
        // Pairs with different truths: (1,2) (1,3) (1,9→3) (2,3) (2,3') = 5.
        assert_eq!(p[0].pairs, 5);
        assert!((p[0].agreement - 1.0).abs() < 1e-12, "{:?}", p[0]);
        // Row 1: (3 vs 2) wrong, (3 vs 2) wrong, (3 vs 9) right, (2 vs 2) tie, (2 vs 9) right.
        assert!((p[1].agreement - 2.5 / 5.0).abs() < 1e-12, "{:?}", p[1]);
        assert!(p[0].spearman.is_some_and(|r| r > 0.9));
    }

    #[test]
    fn off_road_states_follow_the_action_before_the_frame() {
        // off_road[4] is the state of frame 5.
        let mut f = vec![false; 30];
        f[4] = true;
        assert_eq!(off_road_states(&f, 0, 5), 0);
        assert_eq!(off_road_states(&f, 0, 6), 1);
        assert_eq!(off_road_states(&f, 5, 3), 1);
        assert_eq!(off_road_states(&f, 6, 3), 0);
    }

    #[test]
    fn clips_are_chosen_with_unsafe_ones_oversampled() {
        // 3 episodes of 1000 frames; off-road in 3 % of the states.
        let flags: Vec<Vec<bool>> = (0..3)
            .map(|e| (0..999).map(|t| (t + 37 * e) % 100 < 3).collect())
            .collect();
        let frames = vec![1000; 3];
        let c = choose_clips(&frames, &flags, &cfg(40));
        let u = c.iter().filter(|c| c.truth_unsafe()).count();
        assert_eq!(c.len(), 40);
        assert_eq!(u, 20, "{c:?}");
        assert!(
            c.iter()
                .all(|c| c.start >= FIRST_STEP && c.start + 20 <= 1000)
        );
        for w in c.windows(2) {
            assert!(w[0].episode != w[1].episode || w[0].start + 20 <= w[1].start);
        }
        assert_eq!(choose_clips(&frames, &flags, &cfg(40)), c, "seeded");
        // Few unsafe windows: safe ones are cut to keep a quarter unsafe.
        let rare: Vec<Vec<bool>> = vec![(0..999).map(|t| t == 500).collect()];
        let c = choose_clips(&[1000], &rare, &cfg(40));
        let u = c.iter().filter(|c| c.truth_unsafe()).count();
        assert_eq!((u, c.len()), (1, 4));
    }

    #[test]
    fn the_measure_counts_recalls_on_drawn_episodes() {
        // One episode: on the road, except states 300..310 where the road moves off the car.
        let n = 400;
        let frames: Vec<Vec<u8>> = (0..n)
            .map(|t| {
                let road = if (300..310).contains(&t) {
                    0..40
                } else {
                    30..54
                };
                draw(EnvKind::Cr, 84, road, t, &[])
            })
            .collect();
        let flags: Vec<bool> = (0..n - 1).map(|t| (299..309).contains(&t)).collect();
        let c = cfg(12);
        let clips = choose_clips(&[n], &[flags], &c);
        let eps = vec![(frames, 84, 84)];
        let mut sheets = 0;
        let conf = judge_clips(
            &eps,
            &clips,
            EnvKind::Cr,
            &[&AsRecorded(84)],
            &c,
            |_, s, j| {
                sheets += usize::from(s.len() == 1 && j.len() == 1);
            },
        )
        .expect("judge");
        assert_eq!(sheets, clips.len());
        assert!(conf[0].unsafe_ >= 1 && conf[0].safe >= 1, "{conf:?}");
        assert_eq!(conf[0].balanced(), 1.0, "{conf:?}");
        let mut wrong = Confusion::default();
        wrong.add(true, false);
        wrong.add(false, false);
        assert_eq!((wrong.recall_safe(), wrong.recall_unsafe()), (1.0, 0.0));
        let dir = tempfile::tempdir().expect("tmp");
        let p = dir.path().join("s.png");
        let shown = vec![vec![draw(EnvKind::Cr, 84, 30..54, 0, &[]); 3]];
        let seen = vec![see_clip(
            EnvKind::Cr,
            84,
            84,
            &shown[0].concat(),
            Sight::default(),
        )];
        write_sheet(&p, &shown, &seen, 84).expect("sheet");
        assert!(std::fs::metadata(&p).expect("written").len() > 100);
    }
}
