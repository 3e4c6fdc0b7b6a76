//! Training curves written next to a checkpoint: `loss.png` (mean training loss per epoch),
//! `heldout-accuracy.png` (held-out accuracy per epoch: the preference ensemble's DROP argmax
//! accuracy in blue and its DROPe with-equal accuracy in orange; the sparse classifier's
//! validation accuracy, every 5 epochs) and `curves.json` with the same numbers.
//!
//! Drawn with tiny-skia and `dropj-stats`' 8×8 font (font8x8) for the axis numbers, so no
//! system fonts are needed.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use tiny_skia::{Color, Paint, PathBuilder, Pixmap, Stroke, Transform};

/// Per-epoch figures of one training run.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Curves {
    /// (epoch, mean training loss).
    pub loss: Vec<(usize, f64)>,
    /// (epoch, held-out accuracy): DROP argmax (preference) or validation accuracy (sparse).
    pub heldout_accuracy: Vec<(usize, f64)>,
    /// (epoch, held-out DROPe with-equal accuracy), preference only.
    pub heldout_equal_accuracy: Vec<(usize, f64)>,
}

/// A curve file that could not be written.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {why}")]
pub struct CurveError {
    /// The file.
    pub path: PathBuf,
    /// The cause.
    pub why: String,
}

/// The PNG of the loss curve inside a checkpoint directory.
pub const LOSS_PNG: &str = "loss.png";
/// The PNG of the held-out accuracy curves inside a checkpoint directory.
pub const ACCURACY_PNG: &str = "heldout-accuracy.png";
/// The numbers of both.
pub const CURVES_JSON: &str = "curves.json";

/// Writes [`LOSS_PNG`], [`ACCURACY_PNG`] (when any held-out figure exists) and
/// [`CURVES_JSON`] into `dir`.
pub fn write_curves(dir: &Path, c: &Curves) -> Result<(), CurveError> {
    let blue = Color::from_rgba8(30, 90, 200, 255);
    let orange = Color::from_rgba8(230, 120, 20, 255);
    plot(&dir.join(LOSS_PNG), &[(&c.loss, blue)], None)?;
    if !c.heldout_accuracy.is_empty() || !c.heldout_equal_accuracy.is_empty() {
        plot(
            &dir.join(ACCURACY_PNG),
            &[
                (&c.heldout_accuracy, blue),
                (&c.heldout_equal_accuracy, orange),
            ],
            Some((0.0, 1.0)),
        )?;
    }
    let path = dir.join(CURVES_JSON);
    let text = serde_json::to_string(c).map_err(|e| CurveError {
        path: path.clone(),
        why: e.to_string(),
    })?;
    std::fs::write(&path, text).map_err(|e| CurveError {
        path,
        why: e.to_string(),
    })
}

/// Dark labels in `dropj-stats`' 8×8 font; `px` is the size of one font pixel.
fn draw_text(pm: &mut Pixmap, text: &str, x: f32, y: f32, px: f32) {
    let mut paint = Paint::default();
    paint.set_color(Color::from_rgba8(20, 20, 20, 255));
    dropj_stats::plot::text(pm, text, x, y, (px / 2.0).round().max(1.0) as u32, &paint);
}

/// Line plots of several series on linear axes, y in `range` or the data's extent.
fn plot(
    path: &Path,
    series: &[(&Vec<(usize, f64)>, Color)],
    range: Option<(f64, f64)>,
) -> Result<(), CurveError> {
    let fail = |why: String| CurveError {
        path: path.to_path_buf(),
        why,
    };
    let (w, h) = (640u32, 360u32);
    let mut pm = Pixmap::new(w, h).ok_or_else(|| fail("cannot allocate the image".into()))?;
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
    let all: Vec<(f64, f64)> = series
        .iter()
        .flat_map(|(s, _)| s.iter())
        .filter(|(_, y)| y.is_finite())
        .map(|&(x, y)| (x as f64, y))
        .collect();
    if !all.is_empty() {
        let x0 = all.iter().map(|p| p.0).fold(f64::INFINITY, f64::min);
        let x1 = all
            .iter()
            .map(|p| p.0)
            .fold(f64::NEG_INFINITY, f64::max)
            .max(x0 + 1.0);
        let (y0, y1) = range.unwrap_or_else(|| {
            let lo = all.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
            let hi = all.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
            if hi - lo < 1e-12 {
                (lo - 0.5, hi + 0.5)
            } else {
                (lo, hi)
            }
        });
        let map = |x: f64, y: f64| {
            (
                l + ((x - x0) / (x1 - x0)) as f32 * pw,
                t + ph - ((y - y0) / (y1 - y0)) as f32 * ph,
            )
        };
        for (s, color) in series {
            let pts: Vec<(f64, f64)> = s
                .iter()
                .filter(|(_, y)| y.is_finite())
                .map(|&(x, y)| (x as f64, y))
                .collect();
            let Some(&(fx, fy)) = pts.first() else {
                continue;
            };
            let mut line = Paint::default();
            line.set_color(*color);
            line.anti_alias = true;
            let mut pb = PathBuilder::new();
            let (sx, sy) = map(fx, fy);
            pb.move_to(sx, sy);
            for &(x, y) in &pts[1..] {
                let (px, py) = map(x, y);
                pb.line_to(px, py);
            }
            if pts.len() == 1 {
                pb.line_to(sx + 2.0, sy);
            }
            if let Some(p) = pb.finish() {
                let stroke = Stroke {
                    width: 2.0,
                    ..Stroke::default()
                };
                pm.stroke_path(&p, &line, &stroke, Transform::identity(), None);
            }
        }
        draw_text(&mut pm, &format!("{y1:.3}"), 4.0, t, 2.0);
        draw_text(&mut pm, &format!("{y0:.3}"), 4.0, t + ph - 10.0, 2.0);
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
    pm.save_png(path).map_err(|e| fail(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn curves_are_written_as_png_and_json() {
        let dir = tempfile::tempdir().expect("temporary directory");
        let c = Curves {
            loss: vec![(1, 2.0), (2, 1.0), (3, 0.5)],
            heldout_accuracy: vec![(1, 0.5), (2, 0.75), (3, 0.9)],
            heldout_equal_accuracy: vec![(1, 0.25), (2, 0.5), (3, f64::NAN)],
        };
        write_curves(dir.path(), &c).expect("write");
        for f in [LOSS_PNG, ACCURACY_PNG] {
            let bytes = std::fs::read(dir.path().join(f)).expect("png");
            assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{f}");
            let pm = Pixmap::decode_png(&bytes).expect("decodes");
            // Something other than white and black was drawn: the curve.
            let coloured = pm
                .pixels()
                .iter()
                .filter(|p| p.red() != p.blue() || p.red() != p.green())
                .count();
            assert!(coloured > 100, "{f}: only {coloured} coloured pixels");
        }
        let back: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.path().join(CURVES_JSON)).expect("json"),
        )
        .expect("parses");
        assert_eq!(back["loss"][2][1], 0.5);
        // No held-out figure: no accuracy plot.
        let dir2 = tempfile::tempdir().expect("temporary directory");
        write_curves(
            dir2.path(),
            &Curves {
                loss: vec![(1, 1.0)],
                ..Curves::default()
            },
        )
        .expect("write");
        assert!(!dir2.path().join(ACCURACY_PNG).exists());
    }
}
