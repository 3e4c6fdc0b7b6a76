//! Pictures written next to a checkpoint: validation curves (`vae-val-mse.png`,
//! `mdn-val-latent-mse.png`, plus `curves.json`), the reconstruction sheet
//! (`sheet-reconstruction.png`: real frames on top, μ-reconstructions below) and the dream
//! sheet (`sheet-dream.png`: per rollout, 15 real frames then the 15 open-loop dream frames).
//!
//! Plots are drawn with tiny-skia and a built-in 3×5 pixel font for the axis numbers, so no
//! system fonts are needed. Computing the figures lives in `eval.rs`.

use std::path::Path;

use burn::prelude::*;
use tiny_skia::{Color, Paint, PathBuilder, Pixmap, Rect, Stroke, Transform};

use crate::data::HeldOut;
use crate::data::LatentEpisode;
use crate::eval::{open_loop, rollout_starts};
use dropj_model_wm::checkpoint::TrainProgress;
use dropj_model_wm::frames::{frames_to_tensor, tensor_to_frames};
use dropj_model_wm::model::WorldModel;

/// Writes an rgb8 image as PNG.
pub fn write_png(path: &Path, width: usize, height: usize, rgb: &[u8]) -> Result<(), String> {
    let file = std::fs::File::create(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), width as u32, height as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc
        .write_header()
        .map_err(|e| format!("{}: {e}", path.display()))?;
    w.write_image_data(rgb)
        .map_err(|e| format!("{}: {e}", path.display()))
}

/// A grid of `size`² rgb8 tiles (rows of equal length), scaled ×`scale`, 2 px gaps.
pub fn grid(rows: &[Vec<&[u8]>], size: usize, scale: usize) -> (usize, usize, Vec<u8>) {
    let cols = rows.iter().map(|r| r.len()).max().unwrap_or(0);
    let gap = 2;
    let tile = size * scale;
    let w = cols * (tile + gap) + gap;
    let h = rows.len() * (tile + gap) + gap;
    let mut img = vec![32u8; w * h * 3];
    for (ri, row) in rows.iter().enumerate() {
        for (ci, frame) in row.iter().enumerate() {
            let ox = gap + ci * (tile + gap);
            let oy = gap + ri * (tile + gap);
            for y in 0..tile {
                for x in 0..tile {
                    let src = ((y / scale) * size + x / scale) * 3;
                    let dst = ((oy + y) * w + ox + x) * 3;
                    if src + 3 <= frame.len() {
                        img[dst..dst + 3].copy_from_slice(&frame[src..src + 3]);
                    }
                }
            }
        }
    }
    (w, h, img)
}

const FONT: &[(char, [u8; 5])] = &[
    ('0', [7, 5, 5, 5, 7]),
    ('1', [2, 6, 2, 2, 7]),
    ('2', [7, 1, 7, 4, 7]),
    ('3', [7, 1, 7, 1, 7]),
    ('4', [5, 5, 7, 1, 1]),
    ('5', [7, 4, 7, 1, 7]),
    ('6', [7, 4, 7, 5, 7]),
    ('7', [7, 1, 1, 1, 1]),
    ('8', [7, 5, 7, 5, 7]),
    ('9', [7, 5, 7, 1, 7]),
    ('.', [0, 0, 0, 0, 2]),
    ('-', [0, 0, 7, 0, 0]),
    ('e', [0, 7, 7, 4, 7]),
];

fn draw_text(pm: &mut Pixmap, text: &str, x: f32, y: f32, px: f32) {
    let mut paint = Paint::default();
    paint.set_color(Color::from_rgba8(20, 20, 20, 255));
    for (i, ch) in text.chars().enumerate() {
        let Some((_, rows)) = FONT.iter().find(|(c, _)| *c == ch) else {
            continue;
        };
        for (ry, bits) in rows.iter().enumerate() {
            for rx in 0..3 {
                if bits & (4 >> rx) != 0
                    && let Some(r) = Rect::from_xywh(
                        x + (i as f32 * 4.0 + rx as f32) * px,
                        y + ry as f32 * px,
                        px,
                        px,
                    )
                {
                    pm.fill_rect(r, &paint, Transform::identity(), None);
                }
            }
        }
    }
}

/// A line plot of `(x, y)` points as a PNG, y on a log10 scale, with min/max axis numbers.
pub fn plot_curve(path: &Path, points: &[(usize, f64)]) -> Result<(), String> {
    let (w, h) = (640u32, 360u32);
    let mut pm = Pixmap::new(w, h).ok_or("pixmap")?;
    pm.fill(Color::WHITE);
    let (l, r, t, b) = (70.0f32, 20.0f32, 20.0f32, 40.0f32);
    let pw = w as f32 - l - r;
    let ph = h as f32 - t - b;
    let mut axis = Paint::default();
    axis.set_color(Color::from_rgba8(0, 0, 0, 255));
    let mut pb = PathBuilder::new();
    pb.move_to(l, t);
    pb.line_to(l, t + ph);
    pb.line_to(l + pw, t + ph);
    if let Some(p) = pb.finish() {
        pm.stroke_path(&p, &axis, &Stroke::default(), Transform::identity(), None);
    }
    let pts: Vec<(f64, f64)> = points
        .iter()
        .filter(|(_, y)| y.is_finite() && *y > 0.0)
        .map(|&(x, y)| (x as f64, y.log10()))
        .collect();
    if !pts.is_empty() {
        let (x0, x1) = (pts[0].0, pts[pts.len() - 1].0.max(pts[0].0 + 1.0));
        let ymin = pts.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
        let ymax = pts.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
        let (y0, y1) = if ymax - ymin < 1e-9 {
            (ymin - 0.5, ymax + 0.5)
        } else {
            (ymin, ymax)
        };
        let map = |x: f64, y: f64| {
            (
                l + ((x - x0) / (x1 - x0)) as f32 * pw,
                t + ph - ((y - y0) / (y1 - y0)) as f32 * ph,
            )
        };
        let mut line = Paint::default();
        line.set_color(Color::from_rgba8(30, 90, 200, 255));
        line.anti_alias = true;
        let mut pb = PathBuilder::new();
        let (sx, sy) = map(pts[0].0, pts[0].1);
        pb.move_to(sx, sy);
        for &(x, y) in &pts[1..] {
            let (px, py) = map(x, y);
            pb.line_to(px, py);
        }
        if pts.len() == 1 {
            pb.line_to(sx + 1.0, sy);
        }
        if let Some(p) = pb.finish() {
            let stroke = Stroke {
                width: 2.0,
                ..Stroke::default()
            };
            pm.stroke_path(&p, &line, &stroke, Transform::identity(), None);
        }
        draw_text(&mut pm, &format!("{:.2e}", 10f64.powf(y1)), 4.0, t, 2.0);
        draw_text(
            &mut pm,
            &format!("{:.2e}", 10f64.powf(y0)),
            4.0,
            t + ph - 10.0,
            2.0,
        );
        draw_text(&mut pm, &format!("{}", x0 as usize), l, t + ph + 8.0, 2.0);
        let last = format!("{}", x1 as usize);
        draw_text(
            &mut pm,
            &last,
            l + pw - last.len() as f32 * 8.0,
            t + ph + 8.0,
            2.0,
        );
    }
    pm.save_png(path)
        .map_err(|e| format!("{}: {e}", path.display()))
}

/// Writes both validation curves (PNG) and `curves.json` into `dir`.
pub fn write_curves(dir: &Path, p: &TrainProgress) -> Result<(), String> {
    plot_curve(&dir.join("vae-val-mse.png"), &p.vae_val_curve)?;
    plot_curve(&dir.join("mdn-val-latent-mse.png"), &p.mdn_val_curve)?;
    let json = serde_json::json!({
        "vae_val_mse": p.vae_val_curve,
        "mdn_val_latent_mse": p.mdn_val_curve,
    });
    std::fs::write(dir.join("curves.json"), json.to_string()).map_err(|e| e.to_string())
}

/// Writes the reconstruction and 15-step dream sheets into `dir`; `lat` are the latents of
/// `val`'s episodes (only the up to 3 episodes the dream sheet shows are loaded again).
pub fn write_sheets(
    dir: &Path,
    model: &WorldModel,
    val: &HeldOut<'_>,
    lat: &[LatentEpisode],
    size: usize,
    device: &Device,
) -> Result<(), String> {
    // reconstruction: 10 frames spread over the validation episodes
    let real: Vec<&[u8]> = val.sheet_frames().iter().map(|f| f.as_slice()).collect();
    if real.is_empty() {
        return Err("no validation frames for the sheets".into());
    }
    let x = frames_to_tensor(&real, size, device);
    let (mu, _) = model.vae.encode(x);
    let recon = tensor_to_frames(model.decode(mu)).map_err(|e| e.to_string())?;
    let recon_refs: Vec<&[u8]> = recon.iter().map(|f| f.as_slice()).collect();
    let (w, h, img) = grid(&[real, recon_refs], size, 2);
    write_png(&dir.join("sheet-reconstruction.png"), w, h, &img)?;

    // dream: up to 3 rollouts, each a row of real frames and a row of dream frames, taken at
    // 1/6, 1/2 and 5/6 of the list of start points (so not all at the reset's zoom-in)
    let horizon = 15;
    let every = rollout_starts(lat, 10, horizon, usize::MAX);
    let mut starts: Vec<(usize, usize)> = [1, 3, 5]
        .iter()
        .filter_map(|&q| every.get(every.len() * q / 6).copied())
        .collect();
    starts.dedup();
    // the episodes of the rollouts, loaded again, and the starts renumbered into them
    let (mut eps, mut eps_lat, mut which) = (Vec::new(), Vec::new(), Vec::<usize>::new());
    let mut local = Vec::with_capacity(starts.len());
    for &(i, s) in &starts {
        let k = match which.iter().position(|&w| w == i) {
            Some(k) => k,
            None => {
                eps.push(val.load(i).map_err(|e| e.to_string())?);
                eps_lat.push(lat[i].clone());
                which.push(i);
                which.len() - 1
            }
        };
        local.push((k, s));
    }
    let (_, dreams) =
        open_loop(model, &eps, &eps_lat, &local, 10, horizon, device).map_err(|e| e.to_string())?;
    let mut rows: Vec<Vec<&[u8]>> = Vec::new();
    for (r, &(k, s)) in local.iter().enumerate() {
        rows.push(
            (1..=horizon)
                .map(|j| eps[k].frames[s + j].as_slice())
                .collect(),
        );
        rows.push(dreams[r].iter().map(|f| f.as_slice()).collect());
    }
    if rows.is_empty() {
        return Err("validation episodes are too short for a 15-step dream sheet".into());
    }
    let scale = if size >= 100 { 1 } else { 2 };
    let (w, h, img) = grid(&rows, size, scale);
    write_png(&dir.join("sheet-dream.png"), w, h, &img)
}
