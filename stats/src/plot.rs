//! Box plots as PNG, one per metric of an evaluation: one box per method (quartiles by linear
//! interpolation, whiskers to the furthest value within 1.5 IQR of the box, every episode drawn
//! as a point), the method names under the boxes and a numbered y axis. Drawn with tiny-skia;
//! the labels use font8x8's 8×8 bitmap glyphs, so no system font is needed.

use font8x8::legacy::BASIC_LEGACY;
use tiny_skia::{Color, Paint, PathBuilder, Pixmap, Rect, Stroke, Transform};

use crate::describe::describe;
use crate::error::StatsError;

/// What one box plot shows: a title, the y axis' label and one (name, values) group per box.
#[derive(Debug, Clone, PartialEq)]
pub struct BoxPlot {
    pub title: String,
    pub y_label: String,
    pub groups: Vec<(String, Vec<f64>)>,
}

/// Height of every plot in pixels; the width grows with the number of boxes
/// (see [`plot_size`]).
pub const HEIGHT: u32 = 440;
const SLOT: u32 = 120;
const LEFT: f32 = 130.0;
const RIGHT: f32 = 30.0;
const TOP: f32 = 56.0;
const BOTTOM: f32 = 70.0;

/// The (width, height) of a plot with `boxes` boxes.
pub fn plot_size(boxes: usize) -> (u32, u32) {
    let w = LEFT as u32 + RIGHT as u32 + SLOT * boxes.max(1) as u32;
    (w.max(480), HEIGHT)
}

/// One box's figures (matplotlib's definitions).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxStats {
    pub q1: f64,
    pub median: f64,
    pub q3: f64,
    /// The smallest value ≥ q1 − 1.5 IQR.
    pub whisker_lo: f64,
    /// The largest value ≤ q3 + 1.5 IQR.
    pub whisker_hi: f64,
}

/// The box of a non-empty finite sample.
pub fn box_stats(x: &[f64]) -> Result<BoxStats, StatsError> {
    let d = describe(x)?;
    let iqr = d.q3 - d.q1;
    let (lo_fence, hi_fence) = (d.q1 - 1.5 * iqr, d.q3 + 1.5 * iqr);
    let whisker_lo = x
        .iter()
        .copied()
        .filter(|&v| v >= lo_fence)
        .fold(f64::INFINITY, f64::min)
        .min(d.q1);
    let whisker_hi = x
        .iter()
        .copied()
        .filter(|&v| v <= hi_fence)
        .fold(f64::NEG_INFINITY, f64::max)
        .max(d.q3);
    Ok(BoxStats {
        q1: d.q1,
        median: d.median,
        q3: d.q3,
        whisker_lo,
        whisker_hi,
    })
}

const PALETTE: [(u8, u8, u8); 8] = [
    (116, 169, 207),
    (252, 141, 89),
    (145, 207, 96),
    (217, 152, 203),
    (255, 217, 102),
    (141, 211, 199),
    (190, 186, 218),
    (204, 204, 204),
];

fn paint(r: u8, g: u8, b: u8, a: u8) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color_rgba8(r, g, b, a);
    p.anti_alias = true;
    p
}

fn rect(pm: &mut Pixmap, x: f32, y: f32, w: f32, h: f32, p: &Paint) {
    if let Some(r) = Rect::from_xywh(x, y, w.max(0.5), h.max(0.5)) {
        pm.fill_rect(r, p, Transform::identity(), None);
    }
}

fn line(pm: &mut Pixmap, x0: f32, y0: f32, x1: f32, y1: f32, width: f32, p: &Paint) {
    // tiny-skia cannot stroke a zero-length path (a whisker that ends at its box)
    if (x1 - x0).abs() + (y1 - y0).abs() < 0.01 {
        return;
    }
    let mut pb = PathBuilder::new();
    pb.move_to(x0, y0);
    pb.line_to(x1, y1);
    if let Some(path) = pb.finish() {
        let stroke = Stroke {
            width,
            ..Stroke::default()
        };
        pm.stroke_path(&path, p, &stroke, Transform::identity(), None);
    }
}

fn glyph(c: char) -> [u8; 8] {
    let i = c as usize;
    if i < 128 {
        BASIC_LEGACY[i]
    } else {
        BASIC_LEGACY['?' as usize]
    }
}

/// Width in pixels of `text` at `scale` (8 px per character and scale unit).
fn text_width(text: &str, scale: u32) -> f32 {
    (text.chars().count() as u32 * 8 * scale) as f32
}

/// Draws `text` with its top-left corner at (x, y), each font pixel `scale` pixels wide (8×8
/// font8x8 glyphs; other crates draw their PNG labels with it too).
pub fn text(pm: &mut Pixmap, s: &str, x: f32, y: f32, scale: u32, p: &Paint) {
    let k = scale as f32;
    for (n, c) in s.chars().enumerate() {
        let gx = x + (n as u32 * 8 * scale) as f32;
        for (row, bits) in glyph(c).iter().enumerate() {
            for col in 0..8 {
                if bits & (1 << col) != 0 {
                    rect(pm, gx + col as f32 * k, y + row as f32 * k, k, k, p);
                }
            }
        }
    }
}

/// Draws `text` turned 90° counter-clockwise, reading bottom to top, with its bottom-left
/// corner at (x, y).
fn text_up(pm: &mut Pixmap, s: &str, x: f32, y: f32, scale: u32, p: &Paint) {
    let k = scale as f32;
    for (n, c) in s.chars().enumerate() {
        let gy = y - ((n as u32 + 1) * 8 * scale) as f32;
        for (row, bits) in glyph(c).iter().enumerate() {
            for col in 0..8 {
                if bits & (1 << col) != 0 {
                    // glyph (col, row) → (row, 7 − col)
                    rect(pm, x + row as f32 * k, gy + (7 - col) as f32 * k, k, k, p);
                }
            }
        }
    }
}

/// A label that fits `width` pixels: scale 2 when it fits, else scale 1, else cut with '~'.
fn fit_label(s: &str, width: f32) -> (String, u32) {
    if text_width(s, 2) <= width {
        return (s.to_string(), 2);
    }
    if text_width(s, 1) <= width {
        return (s.to_string(), 1);
    }
    let keep = ((width / 8.0) as usize).saturating_sub(1);
    (format!("{}~", s.chars().take(keep).collect::<String>()), 1)
}

/// The y axis of values in [lo, hi]: the range padded by 6 % of the span (so no point sits on
/// the frame), round ticks inside it (4 to 8) and the decimals to print them with.
pub fn axis(lo: f64, hi: f64) -> (f64, f64, Vec<f64>, usize) {
    let pad = if hi > lo {
        0.06 * (hi - lo)
    } else {
        (lo.abs() * 0.1).max(1.0)
    };
    let (y_lo, y_hi) = (lo - pad, hi + pad);
    let raw = (y_hi - y_lo) / 6.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let mut ticks = Vec::new();
    let mut k = (y_lo / step).ceil();
    while k * step <= y_hi && ticks.len() < 20 {
        let t = k * step;
        ticks.push(if t.abs() < step * 1e-9 { 0.0 } else { t });
        k += 1.0;
    }
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10().floor()) as usize + usize::from((step / mag - 2.5).abs() < 1e-9)
    };
    (y_lo, y_hi, ticks, decimals)
}

/// Method names under their boxes: one line each at scale 2 when every name fits its slot,
/// otherwise at scale 1, wrapped at spaces onto two lines and cut with '~' past that.
fn name_lines(names: &[&str], width: f32) -> (Vec<Vec<String>>, u32) {
    if names.iter().all(|n| text_width(n, 2) <= width) {
        return (names.iter().map(|n| vec![n.to_string()]).collect(), 2);
    }
    let per_line = ((width / 8.0) as usize).max(2);
    let wrap = |name: &str| -> Vec<String> {
        let mut lines: Vec<String> = vec![String::new()];
        for word in name.split_whitespace() {
            let last = lines.last_mut().expect("one line at least");
            if last.is_empty() {
                last.push_str(word);
            } else if last.chars().count() + 1 + word.chars().count() <= per_line {
                last.push(' ');
                last.push_str(word);
            } else {
                lines.push(word.to_string());
            }
        }
        if lines.len() > 2 {
            let rest = lines[1..].join(" ");
            lines.truncate(1);
            lines.push(rest);
        }
        for line in &mut lines {
            if line.chars().count() > per_line {
                *line = format!("{}~", line.chars().take(per_line - 1).collect::<String>());
            }
        }
        lines
    };
    (names.iter().map(|n| wrap(n)).collect(), 1)
}

/// Draws the box plot and returns it encoded as PNG (size [`plot_size`]).
pub fn box_plot_png(plot: &BoxPlot) -> Result<Vec<u8>, StatsError> {
    if plot.groups.is_empty() {
        return Err(StatsError::Empty {
            what: "box plot groups".into(),
        });
    }
    let mut boxes = Vec::with_capacity(plot.groups.len());
    for (name, values) in &plot.groups {
        boxes.push(box_stats(values).map_err(|e| StatsError::Report(format!("{name}: {e}")))?);
    }
    let (w, h) = plot_size(plot.groups.len());
    let mut pm = Pixmap::new(w, h).ok_or_else(|| StatsError::Report("plot size".into()))?;
    pm.fill(Color::WHITE);
    let black = paint(0, 0, 0, 255);
    let grey = paint(225, 225, 225, 255);

    let lo = plot
        .groups
        .iter()
        .flat_map(|g| &g.1)
        .copied()
        .fold(f64::INFINITY, f64::min);
    let hi = plot
        .groups
        .iter()
        .flat_map(|g| &g.1)
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    let (y_lo, y_hi, tick_values, decimals) = axis(lo, hi);
    let plot_top = TOP;
    let plot_bottom = h as f32 - BOTTOM;
    let plot_right = w as f32 - RIGHT;
    let y_of = |v: f64| -> f32 {
        plot_bottom - ((v - y_lo) / (y_hi - y_lo)) as f32 * (plot_bottom - plot_top)
    };

    // title, centred
    let (title, ts) = fit_label(&plot.title, w as f32 - 20.0);
    text(
        &mut pm,
        &title,
        (w as f32 - text_width(&title, ts)) / 2.0,
        14.0,
        ts,
        &black,
    );
    // y axis: grid, ticks and numbers (one scale for every number)
    let tick_labels: Vec<String> = tick_values
        .iter()
        .map(|t| format!("{t:.decimals$}"))
        .collect();
    let ts_y = if tick_labels.iter().all(|l| text_width(l, 2) <= LEFT - 34.0) {
        2
    } else {
        1
    };
    for (&t, label) in tick_values.iter().zip(&tick_labels) {
        let y = y_of(t);
        line(&mut pm, LEFT, y, plot_right, y, 1.0, &grey);
        line(&mut pm, LEFT - 6.0, y, LEFT, y, 1.5, &black);
        let x = LEFT - 10.0 - text_width(label, ts_y);
        text(&mut pm, label, x, y - 4.0 * ts_y as f32, ts_y, &black);
    }
    let (ylab, ys) = fit_label(&plot.y_label, plot_bottom - plot_top);
    let ylab_len = text_width(&ylab, ys);
    text_up(
        &mut pm,
        &ylab,
        8.0,
        (plot_top + plot_bottom + ylab_len) / 2.0,
        ys,
        &black,
    );
    line(&mut pm, LEFT, plot_top, LEFT, plot_bottom, 1.5, &black);
    line(
        &mut pm,
        LEFT,
        plot_bottom,
        plot_right,
        plot_bottom,
        1.5,
        &black,
    );

    let slot = (plot_right - LEFT) / plot.groups.len() as f32;
    let names: Vec<&str> = plot.groups.iter().map(|g| g.0.as_str()).collect();
    let (name_rows, ns) = name_lines(&names, slot - 6.0);
    let half = (slot * 0.3).min(40.0);
    for (i, ((_, values), b)) in plot.groups.iter().zip(&boxes).enumerate() {
        let cx = LEFT + slot * (i as f32 + 0.5);
        let (r, g, bl) = PALETTE[i % PALETTE.len()];
        // whiskers and caps
        for (from, to) in [(b.q1, b.whisker_lo), (b.q3, b.whisker_hi)] {
            line(&mut pm, cx, y_of(from), cx, y_of(to), 1.5, &black);
            line(
                &mut pm,
                cx - half / 2.0,
                y_of(to),
                cx + half / 2.0,
                y_of(to),
                1.5,
                &black,
            );
        }
        // the box (at least 2 px high so an all-equal sample still shows) and its median
        let (top, bottom) = (y_of(b.q3), y_of(b.q1));
        let bh = (bottom - top).max(2.0);
        rect(
            &mut pm,
            cx - half,
            top,
            2.0 * half,
            bh,
            &paint(r, g, bl, 255),
        );
        for (x0, y0, x1, y1) in [
            (cx - half, top, cx + half, top),
            (cx - half, top + bh, cx + half, top + bh),
            (cx - half, top, cx - half, top + bh),
            (cx + half, top, cx + half, top + bh),
        ] {
            line(&mut pm, x0, y0, x1, y1, 1.5, &black);
        }
        let my = y_of(b.median);
        line(
            &mut pm,
            cx - half,
            my,
            cx + half,
            my,
            3.0,
            &paint(140, 20, 20, 255),
        );
        // every episode as a point, spread sideways by a fixed low-discrepancy pattern;
        // points outside the whiskers (outliers) hollow and red
        for (n, &v) in values.iter().enumerate() {
            let frac = ((n as f64 + 1.0) * 0.618_033_988_75).fract() as f32 - 0.5;
            let x = cx + frac * half * 1.2;
            let y = y_of(v);
            let outlier = v < b.whisker_lo || v > b.whisker_hi;
            if outlier {
                rect(&mut pm, x - 4.0, y - 4.0, 8.0, 8.0, &paint(200, 0, 0, 255));
                rect(
                    &mut pm,
                    x - 2.0,
                    y - 2.0,
                    4.0,
                    4.0,
                    &paint(255, 255, 255, 255),
                );
            } else {
                rect(&mut pm, x - 3.0, y - 3.0, 6.0, 6.0, &paint(30, 30, 30, 170));
            }
        }
        // the method's name under its box
        let mut y = plot_bottom + 12.0;
        for l in &name_rows[i] {
            text(&mut pm, l, cx - text_width(l, ns) / 2.0, y, ns, &black);
            y += 8.0 * ns as f32 + 3.0;
        }
        let n_label = format!("n={}", values.len());
        text(
            &mut pm,
            &n_label,
            cx - text_width(&n_label, 1) / 2.0,
            plot_bottom + 46.0,
            1,
            &paint(90, 90, 90, 255),
        );
    }
    pm.encode_png()
        .map_err(|e| StatsError::Report(format!("PNG encoding: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn whiskers_stop_at_the_last_value_inside_the_fences() {
        // q1 = 2, q3 = 4, IQR = 2: fences -1 and 7, so 100 is an outlier
        let b = box_stats(&[1.0, 2.0, 3.0, 4.0, 5.0, 100.0, 2.0, 4.0, 3.0]).expect("valid");
        assert_eq!((b.q1, b.median, b.q3), (2.0, 3.0, 4.0));
        assert_eq!((b.whisker_lo, b.whisker_hi), (1.0, 5.0));
    }

    #[test]
    fn ticks_are_round_and_inside_the_padded_range() {
        let (lo, hi, t, d) = axis(-93.0, 2500.0);
        assert_eq!(d, 0);
        assert!(lo < -93.0 && hi > 2500.0);
        assert_eq!(t, vec![0.0, 500.0, 1000.0, 1500.0, 2000.0, 2500.0]);
        let (_, _, t, d) = axis(0.0, 0.031);
        assert!(t.len() >= 4 && d == 2, "{t:?} {d}");
        let (lo, hi, t, _) = axis(5.0, 5.0);
        assert!(lo < 5.0 && hi > 5.0 && !t.is_empty());
    }

    #[test]
    fn labels_fit_their_slot() {
        assert_eq!(fit_label("DROPJ", 100.0), ("DROPJ".to_string(), 2));
        assert_eq!(fit_label("constant [0, 0.2, 0]", 200.0).1, 1);
        let (cut, _) = fit_label("a very long method name indeed", 80.0);
        assert!(text_width(&cut, 1) <= 80.0 && cut.ends_with('~'), "{cut}");
        let (rows, s) = name_lines(&["DROPJ", "random"], 114.0);
        assert_eq!(
            (rows, s),
            (
                vec![vec!["DROPJ".to_string()], vec!["random".to_string()]],
                2
            )
        );
        let (rows, s) = name_lines(&["DROPJ", "constant [0, 0.2, 0]", "scripted driver"], 114.0);
        assert_eq!(s, 1);
        assert_eq!(rows[0], vec!["DROPJ".to_string()]);
        assert_eq!(
            rows[1],
            vec!["constant [0,".to_string(), "0.2, 0]".to_string()]
        );
        assert_eq!(rows[2], vec!["scripted".to_string(), "driver".to_string()]);
        let (rows, _) = name_lines(
            &["aaaaaaaaaaaaaaaaaaaaaaaaa bbb ccc ddd eee fff ggg hhh iii"],
            114.0,
        );
        assert_eq!(rows[0].len(), 2);
        assert!(
            rows[0].iter().all(|l| text_width(l, 1) <= 114.0),
            "{rows:?}"
        );
    }
}
