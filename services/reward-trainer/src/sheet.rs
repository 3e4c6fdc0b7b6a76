//! Does the learned reward go down on grass? r̂ along a *real* recorded episode, in the states
//! the MPC controller sees there: z_t = μ(frame_t) of the world model's VAE, (c, h) advanced
//! with the real μ and the recorded action by the MDN-RNN (τ = 0.1 mean), reset to zero when
//! t % 50 == 0 (the controller's rule), and r̂_t = r̂([z_t | c_t | h_t | a_t]) with a_t scaled
//! to [−1, 1] for preference models (raw, as class rewards, for sparse ones). The simulator's
//! recorded off-road flag of frame t says whether the state is on grass; it is never shown to
//! the reward model and is only used here to measure it.
//!
//! [`summarize`] compares r̂ on grass steps with r̂ on road steps (difference of means and a
//! one-sided Mann–Whitney U test that grass is lower, with `dropj-stats`), and [`write_sheet`]
//! draws frames of the episode with r̂ under them and the whole r̂ curve with the grass steps
//! shaded.

use std::path::{Path, PathBuf};

use burn::prelude::{Device, Tensor, TensorData};
use dropj_dataset::Episode;
use dropj_env::keyboard::scale_action;
use dropj_model_wm::WorldModel;
use dropj_model_wm::frames::{frames_to_tensor, preprocess_frame};
use serde::Serialize;
use tiny_skia::{Color, Paint, Pixmap, Rect, Transform};

/// Dark grey labels, font pixels `scale` wide.
fn draw_text(pm: &mut Pixmap, s: &str, x: f32, y: f32, scale: f32) {
    let mut p = Paint::default();
    p.set_color(Color::from_rgba8(20, 20, 20, 255));
    dropj_stats::plot::text(pm, s, x, y, scale as u32, &p);
}

use dropj_model_reward::checkpoint::RewardModel;

/// The controller's (c, h) reset period.
pub const RESET_EVERY: usize = 50;

/// Why a sheet could not be made: one line for people.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct SheetError(pub String);

/// One step of the episode.
#[derive(Debug, Clone, Serialize)]
pub struct Reading {
    /// Step t (frame t, action t).
    pub step: usize,
    /// r̂ of the state of frame t and action t.
    pub reward: f32,
    /// The simulator's off-road flag of frame t (false at t = 0).
    pub off_road: bool,
    /// The environment's reward of action t.
    pub env_reward: f32,
}

/// r̂ on grass against r̂ on road.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// Steps read.
    pub steps: usize,
    /// Steps on road / on grass.
    pub road_steps: usize,
    /// Steps on grass.
    pub grass_steps: usize,
    /// Mean r̂ on road steps.
    pub road_mean: f64,
    /// Mean r̂ on grass steps (NaN without any).
    pub grass_mean: f64,
    /// road_mean − grass_mean (positive: the reward is lower on grass).
    pub difference: f64,
    /// One-sided Mann–Whitney U p-value that grass r̂ is stochastically less than road r̂
    /// (None when one of the samples is empty).
    pub p_grass_lower: Option<f64>,
    /// U statistic of the grass sample.
    pub u_grass: Option<f64>,
}

/// r̂ at every step of `ep` (all but the last frame, which has no action); `size` is the
/// model's input size (its manifest's `arch.vae.input_size_px`).
pub fn readings(
    wm: &WorldModel,
    size: usize,
    device: &Device,
    reward: &RewardModel,
    ep: &Episode,
) -> Result<Vec<Reading>, SheetError> {
    let (d, m) = (wm.z_dim(), wm.hidden());
    let input = match reward {
        RewardModel::Preference(p) => p.input(),
        RewardModel::Sparse(s) => s.input(),
    };
    if input != d + 2 * m + 3 {
        return Err(SheetError(format!(
            "the reward model takes rows of {input} values, this world model's are {} ([z {d} | c {m} | h {m} | a 3])",
            d + 2 * m + 3
        )));
    }
    let t_n = ep.actions.len().min(ep.frames.len().saturating_sub(1));
    if t_n == 0 {
        return Err(SheetError("the episode has no step".into()));
    }
    // μ of every frame, 64 at a time.
    let mut mu: Vec<f32> = Vec::with_capacity(t_n * d);
    for chunk in (0..t_n).collect::<Vec<_>>().chunks(64) {
        let frames: Vec<Vec<u8>> = chunk
            .iter()
            .map(|&i| {
                preprocess_frame(&ep.frames[i], ep.width as usize, ep.height as usize, size)
                    .map_err(|e| SheetError(format!("frame {i}: {e}")))
            })
            .collect::<Result<_, _>>()?;
        let refs: Vec<&[u8]> = frames.iter().map(Vec::as_slice).collect();
        let x = frames_to_tensor(&refs, size, device);
        mu.extend(
            wm.encode_mu(x)
                .map_err(|e| SheetError(format!("encoding frames: {e}")))?,
        );
    }
    let mut rows: Vec<f32> = Vec::with_capacity(t_n * input);
    let (mut c, mut h) = (vec![0f32; m], vec![0f32; m]);
    let scaled = matches!(reward, RewardModel::Preference(_));
    for t in 0..t_n {
        if t % RESET_EVERY == 0 {
            c.iter_mut().for_each(|v| *v = 0.0);
            h.iter_mut().for_each(|v| *v = 0.0);
        }
        let z = &mu[t * d..(t + 1) * d];
        let a = ep.actions[t];
        rows.extend_from_slice(z);
        rows.extend_from_slice(&c);
        rows.extend_from_slice(&h);
        let shown = if scaled { scale_action(&a) } else { a };
        rows.extend_from_slice(&[shown.steer, shown.gas, shown.brake]);
        if t + 1 < t_n {
            let state = dropj_model_wm::WorldModelState {
                z: z.to_vec(),
                c: c.clone(),
                h: h.clone(),
            };
            let batch = wm
                .batch_from_states(&[state], device)
                .map_err(|e| SheetError(format!("step {t}: {e}")))?;
            let act = Tensor::from_data(
                TensorData::new(vec![a.steer, a.gas, a.brake], [1, 3]),
                device,
            );
            let next = wm
                .states_from_batch(wm.step_mean(batch, act, 0.1))
                .map_err(|e| SheetError(format!("step {t}: {e}")))?;
            let Some(n) = next.into_iter().next() else {
                return Err(SheetError(format!("step {t}: the model returned no state")));
            };
            c = n.c;
            h = n.h;
        }
    }
    let r = match reward {
        RewardModel::Preference(p) => p.reward(&rows),
        RewardModel::Sparse(s) => s.class_reward(&rows),
    }
    .map_err(|e| SheetError(format!("reward: {e}")))?;
    Ok((0..t_n)
        .map(|t| Reading {
            step: t,
            reward: r[t],
            off_road: t > 0 && ep.off_road.get(t - 1).copied().unwrap_or(false),
            env_reward: ep.rewards.get(t).copied().unwrap_or(0.0),
        })
        .collect())
}

/// r̂ on grass against r̂ on road.
pub fn summarize(readings: &[Reading]) -> Summary {
    let road: Vec<f64> = readings
        .iter()
        .filter(|r| !r.off_road)
        .map(|r| f64::from(r.reward))
        .collect();
    let grass: Vec<f64> = readings
        .iter()
        .filter(|r| r.off_road)
        .map(|r| f64::from(r.reward))
        .collect();
    let mean = |v: &[f64]| {
        if v.is_empty() {
            f64::NAN
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    let test = (!road.is_empty() && !grass.is_empty())
        .then(|| {
            dropj_stats::mann_whitney_u_with(&grass, &road, dropj_stats::Alternative::Less).ok()
        })
        .flatten();
    Summary {
        steps: readings.len(),
        road_steps: road.len(),
        grass_steps: grass.len(),
        road_mean: mean(&road),
        grass_mean: mean(&grass),
        difference: mean(&road) - mean(&grass),
        p_grass_lower: test.as_ref().map(|t| t.p),
        u_grass: test.as_ref().map(|t| t.u1),
    }
}

/// Writes `sheet.png` (frames with r̂ under them, then r̂ over the whole episode with grass
/// steps shaded red), `steps.csv` and `summary.json` into `dir`; returns the sheet's path.
pub fn write_sheet(
    dir: &Path,
    ep: &Episode,
    readings: &[Reading],
    summary: &Summary,
) -> Result<PathBuf, SheetError> {
    let io =
        |what: &str, e: std::io::Error| SheetError(format!("{what} in {}: {e}", dir.display()));
    std::fs::create_dir_all(dir).map_err(|e| io("creating the folder", e))?;
    let mut csv = String::from("step,r_hat,off_road,env_reward\n");
    for r in readings {
        csv.push_str(&format!(
            "{},{},{},{}\n",
            r.step,
            r.reward,
            u8::from(r.off_road),
            r.env_reward
        ));
    }
    std::fs::write(dir.join("steps.csv"), csv).map_err(|e| io("writing steps.csv", e))?;
    let json = serde_json::to_string_pretty(summary).map_err(|e| SheetError(e.to_string()))?;
    std::fs::write(dir.join("summary.json"), json).map_err(|e| io("writing summary.json", e))?;

    // Frames: 12 evenly spaced steps, grass steps preferred where the episode has them so the
    // sheet shows both kinds.
    let (w, hgt) = (ep.width as usize, ep.height as usize);
    let cols = 12usize;
    let thumb = 96usize;
    let mut picks: Vec<usize> = (0..cols)
        .map(|i| i * readings.len().saturating_sub(1) / (cols - 1).max(1))
        .collect();
    let grass: Vec<usize> = readings
        .iter()
        .filter(|r| r.off_road)
        .map(|r| r.step)
        .collect();
    if !grass.is_empty() {
        for (k, slot) in picks.iter_mut().enumerate().filter(|(k, _)| k % 2 == 1) {
            *slot = grass[(k / 2) * grass.len() / (cols / 2)];
        }
        picks.sort_unstable();
    }
    let plot_h = 220usize;
    let width = cols * thumb;
    let height = 30 + thumb + 30 + plot_h + 30;
    let mut pm = Pixmap::new(width as u32, height as u32)
        .ok_or_else(|| SheetError("cannot allocate the sheet".into()))?;
    pm.fill(Color::WHITE);
    draw_text(
        &mut pm,
        &format!(
            "r road {:.3}  r grass {:.3}  diff {:.3}  p {}",
            summary.road_mean,
            summary.grass_mean,
            summary.difference,
            summary
                .p_grass_lower
                .map_or("-".to_string(), |p| format!("{p:.2e}"))
        ),
        6.0,
        8.0,
        2.0,
    );
    let y0 = 30usize;
    for (i, &s) in picks.iter().enumerate() {
        let Some(frame) = ep.frames.get(s) else {
            continue;
        };
        for y in 0..thumb {
            for x in 0..thumb {
                let (sx, sy) = (x * w / thumb, y * hgt / thumb);
                let p = (sy * w + sx) * 3;
                if p + 2 >= frame.len() {
                    continue;
                }
                let mut paint = Paint::default();
                paint.set_color(Color::from_rgba8(frame[p], frame[p + 1], frame[p + 2], 255));
                if let Some(r) = Rect::from_xywh((i * thumb + x) as f32, (y0 + y) as f32, 1.0, 1.0)
                {
                    pm.fill_rect(r, &paint, Transform::identity(), None);
                }
            }
        }
        let r = &readings[s];
        draw_text(
            &mut pm,
            &format!("{} {:.2}", s, r.reward),
            (i * thumb + 4) as f32,
            (y0 + thumb + 6) as f32,
            1.0,
        );
        if r.off_road {
            let mut red = Paint::default();
            red.set_color(Color::from_rgba8(220, 40, 40, 255));
            if let Some(b) = Rect::from_xywh(
                (i * thumb) as f32,
                (y0 + thumb + 20) as f32,
                thumb as f32,
                4.0,
            ) {
                pm.fill_rect(b, &red, Transform::identity(), None);
            }
        }
    }
    // r̂ over the episode.
    let py = (y0 + thumb + 30) as f32;
    let (lo, hi) = readings
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), r| {
            (l.min(r.reward), h.max(r.reward))
        });
    let (lo, hi) = if hi - lo < 1e-6 {
        (lo - 0.5, hi + 0.5)
    } else {
        (lo, hi)
    };
    let n = readings.len().max(2) as f32;
    let mut shade = Paint::default();
    shade.set_color(Color::from_rgba8(250, 200, 200, 255));
    let mut dot = Paint::default();
    dot.set_color(Color::from_rgba8(30, 60, 200, 255));
    for r in readings {
        let x = r.step as f32 / (n - 1.0) * (width as f32 - 1.0);
        if r.off_road
            && let Some(b) = Rect::from_xywh(x, py, (width as f32 / n).max(1.0), plot_h as f32)
        {
            pm.fill_rect(b, &shade, Transform::identity(), None);
        }
    }
    for r in readings {
        let x = r.step as f32 / (n - 1.0) * (width as f32 - 1.0);
        let y = py + (1.0 - (r.reward - lo) / (hi - lo)) * (plot_h as f32 - 2.0);
        if let Some(b) = Rect::from_xywh(x, y, 2.0, 2.0) {
            pm.fill_rect(b, &dot, Transform::identity(), None);
        }
    }
    draw_text(&mut pm, &format!("{hi:.3}"), 4.0, py, 2.0);
    draw_text(
        &mut pm,
        &format!("{lo:.3}"),
        4.0,
        py + plot_h as f32 - 12.0,
        2.0,
    );
    draw_text(
        &mut pm,
        "r hat per step, grass steps shaded",
        6.0,
        py + plot_h as f32 + 8.0,
        2.0,
    );
    let path = dir.join("sheet.png");
    pm.save_png(&path)
        .map_err(|e| SheetError(format!("writing {}: {e}", path.display())))?;
    Ok(path)
}

/// `dropj-reward sheet`.
#[derive(clap::Args, Debug)]
pub struct SheetArgs {
    /// The world-model checkpoint the reward model was trained with.
    #[arg(long)]
    pub wm: PathBuf,
    /// The reward-model checkpoint directory.
    #[arg(long)]
    pub reward: PathBuf,
    /// Real recordings (MCAP files or directories; held out from the world model's training
    /// for a fair reading).
    #[arg(long, required = true, num_args = 1..)]
    pub recordings: Vec<PathBuf>,
    /// Which episode of the recordings (in the dataset's order), or `all`.
    #[arg(long, default_value = "0")]
    pub episode: String,
    /// Output folder (one subfolder per episode with `all`).
    #[arg(long)]
    pub out: PathBuf,
}

impl SheetArgs {
    /// What `--check-args` reports.
    pub fn problems(&self) -> Vec<String> {
        let mut p = Vec::new();
        if !self.wm.join("world-model.json").is_file() {
            p.push(format!(
                "--wm {}: not a world-model checkpoint",
                self.wm.display()
            ));
        }
        if !self.reward.is_dir() {
            p.push(format!(
                "--reward {}: no such folder",
                self.reward.display()
            ));
        }
        for r in &self.recordings {
            if !r.exists() {
                p.push(format!(
                    "--recordings {}: no such file or folder",
                    r.display()
                ));
            }
        }
        if self.episode != "all" && self.episode.parse::<usize>().is_err() {
            p.push(format!("--episode {}: a number or `all`", self.episode));
        }
        p
    }
}

/// `dropj-reward sheet`: r̂ along real episodes, on and off the road.
pub fn run(a: SheetArgs) -> anyhow::Result<()> {
    let device = dropj_model_wm::device(false);
    let (wm, wm_manifest) = dropj_model_wm::checkpoint::load(&a.wm, None, &device)?;
    let (reward, manifest) = dropj_model_reward::checkpoint::load(&a.reward, None)?;
    let trained_on = manifest.world_model_hash();
    if let Some(h) = &trained_on
        && *h != wm_manifest.content_hash
    {
        anyhow::bail!(
            "the reward model was trained on world model {h}, --wm {} is {}",
            a.wm.display(),
            wm_manifest.content_hash
        );
    }
    let ds = dropj_dataset::Dataset::open(&a.recordings)?;
    let eps = ds.episodes();
    if eps.is_empty() {
        anyhow::bail!(
            "no episode in the recordings ({} skipped)",
            ds.skipped().len()
        );
    }
    let which: Vec<usize> = if a.episode == "all" {
        (0..eps.len()).collect()
    } else {
        let n: usize = a.episode.parse()?;
        if n >= eps.len() {
            anyhow::bail!("--episode {n}: the recordings hold {} episodes", eps.len());
        }
        vec![n]
    };
    let size = wm_manifest.arch.vae.input_size_px;
    let mut all = Vec::new();
    println!(
        "| episode | seed | steps | grass steps | mean r̂ road | mean r̂ grass | difference | p (grass lower) |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for &n in &which {
        let ep = ds.load(&eps[n])?;
        let readings = readings(&wm, size, &device, &reward, &ep)?;
        let summary = summarize(&readings);
        let dir = if which.len() > 1 {
            a.out.join(format!("episode-{n:03}"))
        } else {
            a.out.clone()
        };
        let png = write_sheet(&dir, &ep, &readings, &summary)?;
        println!(
            "| {n} | {} | {} | {} | {:.4} | {:.4} | {:.4} | {} |",
            ep.seed,
            summary.steps,
            summary.grass_steps,
            summary.road_mean,
            summary.grass_mean,
            summary.difference,
            summary
                .p_grass_lower
                .map_or("-".into(), |p| format!("{p:.3e}"))
        );
        tracing::info!("sheet: {}", png.display());
        all.extend(readings);
    }
    if which.len() > 1 {
        let s = summarize(&all);
        println!(
            "| all | | {} | {} | {:.4} | {:.4} | {:.4} | {} |",
            s.steps,
            s.grass_steps,
            s.road_mean,
            s.grass_mean,
            s.difference,
            s.p_grass_lower.map_or("-".into(), |p| format!("{p:.3e}"))
        );
        std::fs::create_dir_all(&a.out)?;
        std::fs::write(
            a.out.join("summary.json"),
            serde_json::to_string_pretty(&s)?,
        )?;
    }
    println!("sheets and steps.csv in {}", a.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reading(step: usize, reward: f32, off_road: bool) -> Reading {
        Reading {
            step,
            reward,
            off_road,
            env_reward: 0.0,
        }
    }

    #[test]
    fn lower_reward_on_grass_gives_a_positive_difference_and_a_small_p() {
        let r: Vec<Reading> = (0..60)
            .map(|i| {
                reading(
                    i,
                    if i % 3 == 0 { -0.5 } else { 0.4 } + i as f32 * 1e-3,
                    i % 3 == 0,
                )
            })
            .collect();
        let s = summarize(&r);
        assert_eq!((s.grass_steps, s.road_steps), (20, 40));
        assert!(s.difference > 0.85 && s.difference < 0.95, "{s:?}");
        assert!(s.p_grass_lower.is_some_and(|p| p < 1e-6), "{s:?}");
    }

    #[test]
    fn higher_reward_on_grass_is_not_called_lower() {
        let r: Vec<Reading> = (0..40)
            .map(|i| reading(i, if i % 2 == 0 { 1.0 } else { -1.0 }, i % 2 == 0))
            .collect();
        let s = summarize(&r);
        assert!(s.difference < 0.0);
        assert!(s.p_grass_lower.is_some_and(|p| p > 0.99), "{s:?}");
    }

    #[test]
    fn no_grass_gives_no_test() {
        let r: Vec<Reading> = (0..10).map(|i| reading(i, 0.1, false)).collect();
        let s = summarize(&r);
        assert!(s.p_grass_lower.is_none() && s.grass_mean.is_nan());
    }
}
