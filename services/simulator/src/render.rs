//! Top-down rendering of the car envs with the reference camera of gym 0.20: the 1000×800
//! logical window squeezed into the frame (anisotropic), rotation that follows the velocity
//! vector, zoom-in over the first second, the car at (W/2, H/4); draw order background,
//! checkerboard, road, kerbs, chuckholes, cars, indicator bar. Plus [`process_cr_frame`], the
//! Car Racing frame pre-processing of the paper on a [`Frame`] (crop 96→84 rows, PIL-exact
//! Lanczos resize of the width 96→84, exact black → white), which is `dropj-preprocess`'s.
//!
//! Two canvases draw the same scene: [`ScanlineCanvas`], a tiny exact convex-polygon filler that
//! samples pixel centres like OpenGL without anti-aliasing (used for observation frames, where
//! speed matters), and [`SkiaCanvas`] on tiny-skia (anti-aliased, for the large view for people;
//! a test checks the two agree at 96×96 with anti-aliasing off). No physics, no env logic here.

use crate::track::{PLAYFIELD, Track};
use serde::{Deserialize, Serialize};

/// Logical window width of the original, px.
pub const WINDOW_W: f32 = 1000.0;
/// Logical window height of the original, px.
pub const WINDOW_H: f32 = 800.0;
/// Zoom at full zoom-in (`ZOOM · SCALE` = 2.7 · 6).
pub const FULL_ZOOM: f32 = 16.2;
/// Zoom at t = 0 (`0.1 · SCALE`).
pub const START_ZOOM: f32 = 0.6;

/// An RGB frame, rows top to bottom, 3 bytes per pixel.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Frame {
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// `width · height · 3` bytes, rgb8.
    pub data: Vec<u8>,
}

impl Frame {
    /// A black frame.
    pub fn new(width: u32, height: u32) -> Frame {
        Frame {
            width,
            height,
            data: vec![0; (width * height * 3) as usize],
        }
    }
    /// The pixel at (x, y).
    pub fn pixel(&self, x: u32, y: u32) -> [u8; 3] {
        let i = ((y * self.width + x) * 3) as usize;
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }
    /// Encodes as PNG.
    pub fn to_png(&self) -> Result<Vec<u8>, png::EncodingError> {
        let mut out = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut out, self.width, self.height);
            enc.set_color(png::ColorType::Rgb);
            enc.set_depth(png::BitDepth::Eight);
            let mut w = enc.write_header()?;
            w.write_image_data(&self.data)?;
        }
        Ok(out)
    }
}

/// A colour 0..1 → rgb8 as OpenGL converts it (round to nearest).
pub fn rgb8(c: [f32; 3]) -> [u8; 3] {
    c.map(|v| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8)
}

/// Something that fills convex polygons given in pixel coordinates (y down).
pub trait Canvas {
    /// Width and height, px.
    fn size(&self) -> (u32, u32);
    /// Fills everything with `rgb`.
    fn clear(&mut self, rgb: [u8; 3]);
    /// Fills a convex polygon (pixel coordinates, y down).
    fn fill_convex(&mut self, pts: &[[f32; 2]], rgb: [u8; 3]);
    /// Restricts later fills to rows `0..rows` (a canvas may ignore this and draw everything;
    /// `draw_scene` only uses it for rows the indicator bar covers anyway).
    fn limit_rows(&mut self, _rows: u32) {}
}

/// Exact scan-line filling of convex polygons at pixel centres (no anti-aliasing).
///
/// Per polygon, each edge is walked over the rows it spans (one intersection per row and edge,
/// the same arithmetic as testing every edge on every row) and the spans are copied from a
/// row-long colour pattern. `row_limit` stops drawing below a row (the Car Racing observation
/// crops rows 84.. away, so those are not drawn for observations).
#[derive(Debug, Clone)]
pub struct ScanlineCanvas {
    /// The frame drawn into.
    pub frame: Frame,
    /// Rows `row_limit..` are left untouched by `fill_convex`.
    row_limit: u32,
    /// Per-row (left, right) intersections of the polygon being filled.
    spans: Vec<(f32, f32)>,
    /// The colour `pattern` repeats.
    pattern_rgb: Option<[u8; 3]>,
    /// One row of `pattern_rgb`.
    pattern: Vec<u8>,
}

impl ScanlineCanvas {
    /// A black canvas.
    pub fn new(width: u32, height: u32) -> Self {
        ScanlineCanvas {
            frame: Frame::new(width, height),
            row_limit: height,
            spans: vec![(f32::MAX, f32::MIN); height as usize],
            pattern_rgb: None,
            pattern: vec![0; width as usize * 3],
        }
    }
}

/// `x.ceil() as i32` for finite `x` (saturating like `as`), without a libm call.
#[inline]
fn ceil_i32(x: f32) -> i32 {
    let i = x as i32;
    if (i as f32) < x {
        i.saturating_add(1)
    } else {
        i
    }
}

impl Canvas for ScanlineCanvas {
    fn size(&self) -> (u32, u32) {
        (self.frame.width, self.frame.height)
    }
    fn clear(&mut self, rgb: [u8; 3]) {
        if rgb[0] == rgb[1] && rgb[1] == rgb[2] {
            self.frame.data.fill(rgb[0]);
        } else {
            for px in self.frame.data.chunks_exact_mut(3) {
                px.copy_from_slice(&rgb);
            }
        }
    }
    fn limit_rows(&mut self, rows: u32) {
        self.row_limit = rows.min(self.frame.height);
    }
    fn fill_convex(&mut self, pts: &[[f32; 2]], rgb: [u8; 3]) {
        let (w, h) = (self.frame.width as i32, self.row_limit as i32);
        let n = pts.len();
        if n < 3 {
            return;
        }
        let (mut ymin, mut ymax) = (f32::MAX, f32::MIN);
        let (mut xmin, mut xmax) = (f32::MAX, f32::MIN);
        for p in pts {
            ymin = ymin.min(p[1]);
            ymax = ymax.max(p[1]);
            xmin = xmin.min(p[0]);
            xmax = xmax.max(p[0]);
        }
        if !(ymin.is_finite() && ymax.is_finite()) || xmax < 0.0 || xmin > w as f32 {
            return;
        }
        // Rows whose centre y + 0.5 lies in [ymin, ymax).
        let r0 = ceil_i32(ymin - 0.5).max(0);
        let r1 = ceil_i32(ymax - 0.5).min(h);
        if r0 >= r1 {
            return;
        }
        let (r0u, r1u) = (r0 as usize, r1 as usize);
        let spans = &mut self.spans[r0u..r1u];
        spans.fill((f32::MAX, f32::MIN));
        for i in 0..n {
            let a = pts[i];
            let b = pts[(i + 1) % n];
            let (lo, hi) = if a[1] <= b[1] { (a, b) } else { (b, a) };
            if lo[1].partial_cmp(&hi[1]) != Some(std::cmp::Ordering::Less) {
                continue;
            }
            // Rows with lo.y <= centre < hi.y, clipped to r0..r1.
            let mut ra = ceil_i32(lo[1] - 0.5).max(r0);
            while ra < r1 && (ra as f32 + 0.5) < lo[1] {
                ra += 1;
            }
            while ra > r0 && ((ra - 1) as f32 + 0.5) >= lo[1] {
                ra -= 1;
            }
            let mut rb = ceil_i32(hi[1] - 0.5).min(r1);
            while rb > ra && ((rb - 1) as f32 + 0.5) >= hi[1] {
                rb -= 1;
            }
            while rb < r1 && (rb as f32 + 0.5) < hi[1] {
                rb += 1;
            }
            let (dx, dy) = (hi[0] - lo[0], hi[1] - lo[1]);
            for row in ra..rb {
                let yc = row as f32 + 0.5;
                let x = lo[0] + (yc - lo[1]) * dx / dy;
                let s = &mut spans[(row - r0) as usize];
                s.0 = s.0.min(x);
                s.1 = s.1.max(x);
            }
        }
        if self.pattern_rgb != Some(rgb) {
            for px in self.pattern.chunks_exact_mut(3) {
                px.copy_from_slice(&rgb);
            }
            self.pattern_rgb = Some(rgb);
        }
        let width = self.frame.width as usize;
        for (row, &(xl, xr)) in (r0u..r1u).zip(spans.iter()) {
            if xl > xr {
                continue;
            }
            let c0 = ceil_i32(xl - 0.5).max(0);
            let c1 = ceil_i32(xr - 0.5).min(w);
            if c0 >= c1 {
                continue;
            }
            let base = (row * width + c0 as usize) * 3;
            let len = (c1 - c0) as usize * 3;
            self.frame.data[base..base + len].copy_from_slice(&self.pattern[..len]);
        }
    }
}

/// tiny-skia canvas (anti-aliasing optional), for large views.
pub struct SkiaCanvas {
    /// The pixmap drawn into (premultiplied RGBA).
    pub pixmap: tiny_skia::Pixmap,
    /// Anti-aliasing on/off.
    pub anti_alias: bool,
}

impl SkiaCanvas {
    /// A canvas of the given size; `None` for a zero size.
    pub fn new(width: u32, height: u32, anti_alias: bool) -> Option<Self> {
        Some(SkiaCanvas {
            pixmap: tiny_skia::Pixmap::new(width, height)?,
            anti_alias,
        })
    }
    /// The pixels as an rgb8 frame (the canvas is opaque).
    pub fn to_frame(&self) -> Frame {
        let mut f = Frame::new(self.pixmap.width(), self.pixmap.height());
        for (dst, src) in f
            .data
            .chunks_exact_mut(3)
            .zip(self.pixmap.data().chunks_exact(4))
        {
            dst.copy_from_slice(&src[..3]);
        }
        f
    }
}

impl Canvas for SkiaCanvas {
    fn size(&self) -> (u32, u32) {
        (self.pixmap.width(), self.pixmap.height())
    }
    fn clear(&mut self, rgb: [u8; 3]) {
        self.pixmap
            .fill(tiny_skia::Color::from_rgba8(rgb[0], rgb[1], rgb[2], 255));
    }
    fn fill_convex(&mut self, pts: &[[f32; 2]], rgb: [u8; 3]) {
        // Scenes hold polygons with no area (an indicator bar at 0, a wheel stripe turned edge
        // on): they cover no pixel, and tiny-skia would log a warning for each (several a frame:
        // `play` logged ~480 lines a second).
        if is_degenerate(pts) {
            return;
        }
        let mut pb = tiny_skia::PathBuilder::new();
        let Some(first) = pts.first() else { return };
        pb.move_to(first[0], first[1]);
        for p in &pts[1..] {
            pb.line_to(p[0], p[1]);
        }
        pb.close();
        let Some(path) = pb.finish() else { return };
        let mut paint = tiny_skia::Paint::default();
        paint.set_color_rgba8(rgb[0], rgb[1], rgb[2], 255);
        paint.anti_alias = self.anti_alias;
        self.pixmap.fill_path(
            &path,
            &paint,
            tiny_skia::FillRule::Winding,
            tiny_skia::Transform::identity(),
            None,
        );
    }
}

/// True when the bounds of `pts` have no width or no height by tiny-skia's measure
/// (`is_nearly_zero`, 1/4096 px), the paths its `fill_path` refuses with a warning.
fn is_degenerate(pts: &[[f32; 2]]) -> bool {
    const NEARLY_ZERO: f32 = 1.0 / 4096.0;
    let (mut x0, mut x1, mut y0, mut y1) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
    for p in pts {
        x0 = x0.min(p[0]);
        x1 = x1.max(p[0]);
        y0 = y0.min(p[1]);
        y1 = y1.max(p[1]);
    }
    // No points leave the bounds inverted, NaN fails the comparison: degenerate too.
    !(x1 - x0 > NEARLY_ZERO && y1 - y0 > NEARLY_ZERO)
}

/// The reference camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// World point at (W/2, H/4) of the window: the car hull position.
    pub center: [f32; 2],
    /// View rotation, rad: `-hull.angle`, or `atan2(vx, vy)` when |v| > 0.5.
    pub angle_rad: f32,
    /// Window pixels per world unit.
    pub zoom: f32,
}

impl Camera {
    /// The camera of the original for a hull state at simulated time `t_secs` since reset.
    pub fn follow(x: f32, y: f32, hull_angle_rad: f32, vx: f32, vy: f32, t_secs: f32) -> Camera {
        let zoom = START_ZOOM * (1.0 - t_secs).max(0.0) + FULL_ZOOM * t_secs.min(1.0);
        let angle_rad = if (vx * vx + vy * vy).sqrt() > 0.5 {
            vx.atan2(vy)
        } else {
            -hull_angle_rad
        };
        Camera {
            center: [x, y],
            angle_rad,
            zoom,
        }
    }
}

/// World → pixel mapping for a frame size.
#[derive(Debug, Clone, Copy)]
struct Projection {
    m: [f32; 6],
}

impl Projection {
    fn new(cam: &Camera, w: u32, h: u32) -> Self {
        let (s, c) = cam.angle_rad.sin_cos();
        let fx = cam.zoom * w as f32 / WINDOW_W;
        let fy = cam.zoom * h as f32 / WINDOW_H;
        let (cx, cy) = (cam.center[0], cam.center[1]);
        let (w, h) = (w as f32, h as f32);
        // x_px = w/2 + fx (c (x−cx) − s (y−cy)); y_px = h − (h/4 + fy (s (x−cx) + c (y−cy)))
        Projection {
            m: [
                fx * c,
                -fx * s,
                w / 2.0 - fx * (c * cx - s * cy),
                -fy * s,
                -fy * c,
                h - h / 4.0 + fy * (s * cx + c * cy),
            ],
        }
    }
    #[inline]
    fn apply(&self, p: [f32; 2]) -> [f32; 2] {
        let m = &self.m;
        [
            m[0] * p[0] + m[1] * p[1] + m[2],
            m[3] * p[0] + m[4] * p[1] + m[5],
        ]
    }
}

/// A car to draw.
#[derive(Debug, Clone, Copy)]
pub struct CarDraw {
    /// Hull pose (x, y, angle_rad).
    pub hull: [f32; 3],
    /// Wheel poses (x, y, angle_rad).
    pub wheels: [[f32; 3]; 4],
    /// Wheel spin phases, rad (the animated stripe).
    pub phases_rad: [f64; 4],
    /// Hull colour, 0..1.
    pub rgb: [f32; 3],
}

/// The dashboard values of the Car Racing indicator bar.
#[derive(Debug, Clone, Copy, Default)]
pub struct Indicators {
    /// |hull velocity|, units/s.
    pub speed: f32,
    /// Wheel spins, rad/s.
    pub omega: [f32; 4],
    /// Front-left joint angle, rad.
    pub joint_angle_rad: f32,
    /// Hull angular velocity, rad/s.
    pub angvel_radps: f32,
}

/// Everything a frame shows.
#[derive(Debug, Clone)]
pub struct Scene<'a> {
    /// Track (road tiles and kerbs).
    pub track: &'a Track,
    /// Tile colours may change (the original recolours tiles on contact; kept constant here).
    pub cars: &'a [CarDraw],
    /// Chuckhole centres (world units).
    pub chuckholes: &'a [[f32; 2]],
    /// Chuckhole radius, world units.
    pub chuckhole_radius: f32,
    /// Camera.
    pub camera: Camera,
    /// Indicator bar (Car Racing only).
    pub indicators: Option<Indicators>,
}

const BG: [f32; 3] = [0.4, 0.8, 0.4];
const CHECKER: [f32; 3] = [0.4, 0.9, 0.4];
const WHEEL_RGB: [f32; 3] = [0.0, 0.0, 0.0];
const WHEEL_WHITE: [f32; 3] = [0.3, 0.3, 0.3];
const CHUCK_RGB: [f32; 3] = [1.0, 0.6, 0.0];

/// Draws `scene` into `canvas`.
pub fn draw_scene<C: Canvas>(canvas: &mut C, scene: &Scene<'_>) {
    let (w, h) = canvas.size();
    let proj = Projection::new(&scene.camera, w, h);
    canvas.clear([0, 0, 0]);
    // The indicator bar covers the rows whose centres lie below its top edge: the scene need
    // not be drawn there.
    if scene.indicators.is_some() {
        let bar_top_px = h as f32 - 5.0 * (WINDOW_H / 40.0) * (h as f32 / WINDOW_H);
        canvas.limit_rows(ceil_i32(bar_top_px - 0.5).clamp(0, h as i32) as u32);
    }
    let mut buf: Vec<[f32; 2]> = Vec::with_capacity(16);
    let (wf, hf) = (w as f32, h as f32);
    // Projects a world polygon, culls it when it is off the frame, fills it.
    let mut fill = |canvas: &mut C, pts: &[[f32; 2]], rgb: [u8; 3]| {
        buf.clear();
        let (mut x0, mut x1, mut y0, mut y1) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
        for p in pts {
            let q = proj.apply(*p);
            x0 = x0.min(q[0]);
            x1 = x1.max(q[0]);
            y0 = y0.min(q[1]);
            y1 = y1.max(q[1]);
            buf.push(q);
        }
        if x1 < 0.0 || y1 < 0.0 || x0 > wf || y0 > hf {
            return;
        }
        canvas.fill_convex(&buf, rgb);
    };
    let sink = &mut *canvas;
    let pf = PLAYFIELD as f32;
    // World-space cull before projecting: the frame's farthest corner is hypot(500, 600) window
    // px from the car; tiles and checker squares span less than 20 units.
    let reach = 782.0 / scene.camera.zoom.max(1e-3) + 20.0;
    let [cx, cy] = scene.camera.center;
    let near = |p: [f32; 2]| (p[0] - cx).abs() < reach && (p[1] - cy).abs() < reach;
    fill(
        sink,
        &[[-pf, pf], [pf, pf], [pf, -pf], [-pf, -pf]],
        rgb8(BG),
    );
    let k = pf / 20.0;
    let checker = rgb8(CHECKER);
    for xi in (-20..20).step_by(2) {
        for yi in (-20..20).step_by(2) {
            let (x, y) = (k * xi as f32, k * yi as f32);
            if !near([x, y]) {
                continue;
            }
            fill(
                sink,
                &[[x + k, y], [x, y], [x, y + k], [x + k, y + k]],
                checker,
            );
        }
    }
    for t in scene.track.tiles.iter().chain(&scene.track.kerbs) {
        if near(t.pts[0]) {
            fill(sink, &t.pts, rgb8(t.rgb));
        }
    }
    if !scene.chuckholes.is_empty() {
        let r = scene.chuckhole_radius;
        let ring: [[f32; 2]; 15] = std::array::from_fn(|i| {
            let a = (i as f32) * std::f32::consts::TAU / 15.0;
            [a.cos(), a.sin()]
        });
        for c in scene.chuckholes {
            if !near(*c) {
                continue;
            }
            let outer = ring.map(|d| [c[0] + r * d[0], c[1] + r * d[1]]);
            fill(sink, &outer, [0, 0, 0]);
            let inner = ring.map(|d| [c[0] + (r - 0.3) * d[0], c[1] + (r - 0.3) * d[1]]);
            fill(sink, &inner, rgb8(CHUCK_RGB));
        }
    }
    let (ww, wr) = (crate::car::WHEEL_W as f32, crate::car::WHEEL_R as f32);
    for car in scene.cars {
        for (i, wp) in car.wheels.iter().enumerate() {
            let pose = |p: [f32; 2]| {
                let (s, c) = wp[2].sin_cos();
                [wp[0] + c * p[0] - s * p[1], wp[1] + s * p[0] + c * p[1]]
            };
            let quad = [[-ww, wr], [ww, wr], [ww, -wr], [-ww, -wr]].map(pose);
            fill(sink, &quad, rgb8(WHEEL_RGB));
            let a1 = car.phases_rad[i];
            let a2 = a1 + 1.2;
            let (s1, s2) = (a1.sin(), a2.sin());
            let (mut c1, mut c2) = (a1.cos(), a2.cos());
            if s1 > 0.0 && s2 > 0.0 {
                continue;
            }
            if s1 > 0.0 {
                c1 = c1.signum();
            }
            if s2 > 0.0 {
                c2 = c2.signum();
            }
            let (c1, c2) = (c1 as f32, c2 as f32);
            let stripe = [[-ww, wr * c1], [ww, wr * c1], [ww, wr * c2], [-ww, wr * c2]].map(pose);
            fill(sink, &stripe, rgb8(WHEEL_WHITE));
        }
        let (s, c) = car.hull[2].sin_cos();
        let sz = crate::car::SIZE as f32;
        for poly in crate::car::HULL_POLY {
            let mut pts = [[0.0f32; 2]; 8];
            for (q, p) in pts.iter_mut().zip(poly.iter()) {
                let (px, py) = (p[0] as f32 * sz, p[1] as f32 * sz);
                *q = [car.hull[0] + c * px - s * py, car.hull[1] + s * px + c * py];
            }
            fill(sink, &pts[..poly.len().min(8)], rgb8(car.rgb));
        }
    }
    canvas.limit_rows(h);
    if let Some(ind) = scene.indicators {
        draw_indicators(canvas, &ind);
    }
}

/// The indicator bar of the original in window coordinates (bottom 5/40 of the height).
fn draw_indicators(canvas: &mut impl Canvas, ind: &Indicators) {
    let (w, h) = canvas.size();
    let (sx, sy) = (w as f32 / WINDOW_W, h as f32 / WINDOW_H);
    let hf = h as f32;
    let mut rect = |x0: f32, x1: f32, y0: f32, y1: f32, rgb: [f32; 3]| {
        let (xa, xb) = (x0.min(x1) * sx, x0.max(x1) * sx);
        let (ya, yb) = (hf - y0.max(y1) * sy, hf - y0.min(y1) * sy);
        canvas.fill_convex(&[[xa, ya], [xb, ya], [xb, yb], [xa, yb]], rgb8(rgb));
    };
    let s = WINDOW_W / 40.0;
    let hh = WINDOW_H / 40.0;
    rect(0.0, WINDOW_W, 0.0, 5.0 * hh, [0.0, 0.0, 0.0]);
    let mut vertical = |place: f32, val: f32, rgb: [f32; 3]| {
        rect(place * s, (place + 1.0) * s, hh, hh + hh * val, rgb)
    };
    vertical(5.0, 0.02 * ind.speed, [1.0, 1.0, 1.0]);
    vertical(7.0, 0.01 * ind.omega[0], [0.0, 0.0, 1.0]);
    vertical(8.0, 0.01 * ind.omega[1], [0.0, 0.0, 1.0]);
    vertical(9.0, 0.01 * ind.omega[2], [0.2, 0.0, 1.0]);
    vertical(10.0, 0.01 * ind.omega[3], [0.2, 0.0, 1.0]);
    let mut horiz = |place: f32, val: f32, rgb: [f32; 3]| {
        rect(place * s, (place + val) * s, 2.0 * hh, 4.0 * hh, rgb)
    };
    horiz(20.0, -10.0 * ind.joint_angle_rad, [0.0, 1.0, 0.0]);
    horiz(30.0, -0.8 * ind.angvel_radps, [1.0, 0.0, 0.0]);
}

/// The Pillow-exact horizontal Lanczos table of the Car Racing pre-processing; it lives in
/// `dropj-preprocess`, shared with the world model and the ROS 2 bridge.
pub use dropj_preprocess::LanczosH;

/// The paper's Car Racing pre-processing (`utils.process_frame`): rows 0..84 of a 96×96 frame,
/// width resized 96 → 84 with PIL's Lanczos, exact black → white. Returns an 84×84 frame.
pub fn process_cr_frame(frame96: &Frame, lanczos: &LanczosH) -> Frame {
    let mut out = Frame::new(84, 84);
    dropj_preprocess::car_racing_into(&frame96.data, lanczos, &mut out.data);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scanline_fills_pixel_centres_of_a_square() {
        let mut c = ScanlineCanvas::new(8, 8);
        c.fill_convex(&[[1.0, 1.0], [4.0, 1.0], [4.0, 3.0], [1.0, 3.0]], [9, 9, 9]);
        let n = c.frame.data.chunks_exact(3).filter(|p| p[0] == 9).count();
        assert_eq!(n, 3 * 2);
        assert_eq!(c.frame.pixel(1, 1), [9, 9, 9]);
        assert_eq!(c.frame.pixel(4, 1), [0, 0, 0]);
    }

    /// The scan-line rule the filler implements: every edge tested on every row.
    fn fill_reference(f: &mut Frame, pts: &[[f32; 2]], rgb: [u8; 3]) {
        let (w, h) = (f.width as i32, f.height as i32);
        let n = pts.len();
        let ymin = pts.iter().map(|p| p[1]).fold(f32::MAX, f32::min);
        let ymax = pts.iter().map(|p| p[1]).fold(f32::MIN, f32::max);
        let r0 = ((ymin - 0.5).ceil() as i32).max(0);
        let r1 = ((ymax - 0.5).ceil() as i32).min(h);
        for row in r0..r1 {
            let yc = row as f32 + 0.5;
            let (mut xl, mut xr) = (f32::MAX, f32::MIN);
            for i in 0..n {
                let (a, b) = (pts[i], pts[(i + 1) % n]);
                let (lo, hi) = if a[1] <= b[1] { (a, b) } else { (b, a) };
                if yc < lo[1] || yc >= hi[1] {
                    continue;
                }
                let x = lo[0] + (yc - lo[1]) * (hi[0] - lo[0]) / (hi[1] - lo[1]);
                xl = xl.min(x);
                xr = xr.max(x);
            }
            if xl > xr {
                continue;
            }
            let c0 = ((xl - 0.5).ceil() as i32).max(0);
            let c1 = ((xr - 0.5).ceil() as i32).min(w);
            for c in c0..c1 {
                let i = ((row * w + c) * 3) as usize;
                f.data[i..i + 3].copy_from_slice(&rgb);
            }
        }
    }

    #[test]
    fn scanline_filler_equals_the_every_edge_rule() {
        let mut x = 99u32;
        let mut rnd = move |lo: f32, hi: f32| {
            x = x.wrapping_mul(1_103_515_245).wrapping_add(12345);
            lo + (hi - lo) * ((x >> 8) as f32 / (1u32 << 24) as f32)
        };
        let mut c = ScanlineCanvas::new(96, 96);
        let mut reference = Frame::new(96, 96);
        for i in 0..3000u32 {
            // Random convex polygons: points on an ellipse, some snapped to half pixels
            // (edges through pixel centres) and some far outside the frame.
            let (cx, cy) = (rnd(-40.0, 136.0), rnd(-40.0, 136.0));
            let (rx, ry) = (rnd(0.2, 60.0), rnd(0.2, 60.0));
            let k = 3 + (i % 6) as usize;
            let a0 = rnd(0.0, std::f32::consts::TAU);
            let mut pts: Vec<[f32; 2]> = (0..k)
                .map(|j| {
                    let a = a0 + j as f32 * std::f32::consts::TAU / k as f32;
                    [cx + rx * a.cos(), cy + ry * a.sin()]
                })
                .collect();
            if i % 3 == 0 {
                for p in &mut pts {
                    *p = [(p[0] * 2.0).round() / 2.0, (p[1] * 2.0).round() / 2.0];
                }
            }
            let rgb = [(i % 251) as u8, (i % 13) as u8, 7];
            c.fill_convex(&pts, rgb);
            fill_reference(&mut reference, &pts, rgb);
            assert_eq!(c.frame, reference, "polygon {i}: {pts:?}");
        }
    }
}
