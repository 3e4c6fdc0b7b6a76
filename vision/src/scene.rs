//! The labeller's view of a frame: every surface of the simulator's palettes classified by
//! colour (with margins, for the VAE's blur), what lies in the car's footprint, and how far
//! the ground moved between two frames.
//!
//! Both environments draw a car-following view: the camera sits on the agent's hull, rotated
//! with its velocity, at window point (W/2, H/4) of the 1000×800 window, at zoom 16.2 window
//! pixels per world unit once the first second's zoom-in is over. So the agent car is always
//! at the same place of the frame — Car Racing: column 1/2, row 72 of the 84 rows kept of its
//! 96×96 frame (96 → 84 squeezes the width only); Obstacle Car Racing: column 1/2, row 3/4 of
//! 128 — and its wheels span ±1.38 world units across and ±2.2 along. Frames of another size
//! (a model's own resolution) scale with the frame.
//!
//! Palette (rgb8 of the simulator's 0..1 colours): grass (102, 204, 102) with checker squares
//! (102, 230, 102); road tiles grey 102..107; kerbs alternate red (255, 0, 0) and white; the
//! agent's hull (204, 0, 0) with black wheels; other cars blue (0, 0, 204); chuckholes orange
//! (255, 153, 0) discs in a black ring. Car Racing's preprocessing turns exact black into
//! white.

use crate::look::{is_car, is_green, is_road};

/// Which environment drew a frame (it fixes where the car sits and how big it is).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum EnvKind {
    /// Car Racing: 84×84 preprocessed frames.
    Cr,
    /// Obstacle Car Racing: 128×128 frames.
    Ocr,
}

impl EnvKind {
    /// From the broker's names `cr` / `ocr` (and a recording's env id `CarRacing…` /
    /// `ObstCarRacing…`).
    pub fn from_name(name: &str) -> Option<EnvKind> {
        let n = name.to_ascii_lowercase();
        if n == "ocr" || n.starts_with("obstcarracing") || n.starts_with("ocr-") {
            Some(EnvKind::Ocr)
        } else if n == "cr" || n.starts_with("carracing") {
            Some(EnvKind::Cr)
        } else {
            None
        }
    }

    /// Short name.
    pub fn name(self) -> &'static str {
        match self {
            EnvKind::Cr => "cr",
            EnvKind::Ocr => "ocr",
        }
    }

    /// Side of the environment's own frames, pixels.
    pub fn native_px(self) -> usize {
        match self {
            EnvKind::Cr => 84,
            EnvKind::Ocr => 128,
        }
    }

    /// The car's place as fractions of the frame (column, row).
    fn car_frac(self) -> (f32, f32) {
        match self {
            EnvKind::Cr => (0.5, 72.0 / 84.0),
            EnvKind::Ocr => (0.5, 0.75),
        }
    }

    /// Pixels per world unit across and along, as fractions of the frame's width and height.
    fn unit_frac(self) -> (f32, f32) {
        match self {
            // 16.2 window px per unit; 1000 px → 96 → 84 across, 800 → 96 along (84 kept).
            EnvKind::Cr => (16.2 * 84.0 / 1000.0 / 84.0, 16.2 * 96.0 / 800.0 / 84.0),
            EnvKind::Ocr => (16.2 / 1000.0, 16.2 / 800.0),
        }
    }

    /// Pixels per world unit (across, along) in a frame of `w`×`h`.
    pub fn px_per_unit(self, w: usize, h: usize) -> (f32, f32) {
        let (fx, fy) = self.unit_frac();
        (fx * w as f32, fy * h as f32)
    }

    /// The car's centre (column, row) in a frame of `w`×`h`.
    pub fn car_centre(self, w: usize, h: usize) -> (f32, f32) {
        let (fx, fy) = self.car_frac();
        (fx * w as f32, fy * h as f32)
    }
}

/// What a pixel shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Surface {
    /// Road tile grey.
    Road,
    /// Grass or its checker squares.
    Grass,
    /// A kerb's red or white (or Car Racing's white off-playfield).
    Kerb,
    /// A chuckhole's orange.
    Chuckhole,
    /// Another car's blue hull.
    OtherCar,
    /// The agent's own red hull (or its dark red blur).
    OwnCar,
    /// Near black: wheels, a chuckhole's ring.
    Dark,
    /// None of the above (blends of two surfaces).
    Other,
}

/// Classifies one rgb8 pixel; every test is a margin around the palette colour.
pub fn classify(p: [u8; 3]) -> Surface {
    let [r, g, b] = p.map(i32::from);
    let (lo, hi) = (r.min(g).min(b), r.max(g).max(b));
    if is_green(p) {
        Surface::Grass
    } else if r >= 225 && g < 110 && b < 110 {
        // Kerb red is brighter than the car's (204, 0, 0).
        Surface::Kerb
    } else if r >= 170 && (90..=210).contains(&g) && b < 100 && r > g + 35 && g > b + 40 {
        Surface::Chuckhole
    } else if b >= 120 && b > r + 50 && b > g + 50 {
        Surface::OtherCar
    } else if is_car(p) {
        Surface::OwnCar
    } else if lo >= 205 && hi - lo < 35 {
        Surface::Kerb
    } else if is_road(p) {
        Surface::Road
    } else if hi < 70 {
        Surface::Dark
    } else {
        Surface::Other
    }
}

/// A rectangle of pixels, inclusive bounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Footprint {
    /// First column.
    pub x0: usize,
    /// Last column.
    pub x1: usize,
    /// First row.
    pub y0: usize,
    /// Last row.
    pub y1: usize,
}

/// The car's wheels' rectangle in a `w`×`h` frame, widened by `margin_units` world units on
/// every side (0: the wheels' outer edges, ±1.38 across, ±2.2 along).
pub fn footprint(env: EnvKind, w: usize, h: usize, margin_units: f32) -> Footprint {
    let (cx, cy) = env.car_centre(w, h);
    let (ux, uy) = env.px_per_unit(w, h);
    let hx = (1.38 + margin_units) * ux;
    let hy = (2.2 + margin_units) * uy;
    let cl = |v: f32, n: usize| (v.round().max(0.0) as usize).min(n.saturating_sub(1));
    Footprint {
        x0: cl(cx - hx, w),
        x1: cl(cx + hx - 1.0, w),
        y0: cl(cy - hy, h),
        y1: cl(cy + hy - 1.0, h),
    }
}

/// Counts of what lies in the car's footprint (the car's own pixels and dark wheel pixels are
/// left out of `seen`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Under {
    /// Pixels that are not the car's own.
    pub seen: u32,
    /// Road pixels.
    pub road: u32,
    /// Grass pixels.
    pub grass: u32,
    /// Kerb pixels.
    pub kerb: u32,
    /// Chuckhole pixels.
    pub chuckhole: u32,
    /// Other cars' pixels.
    pub other_car: u32,
}

impl Under {
    /// Share of the seen pixels that are grass or kerb.
    pub fn grass_share(&self) -> f32 {
        share(self.grass + self.kerb, self.seen)
    }
    /// Share of the seen pixels that are chuckhole.
    pub fn chuckhole_share(&self) -> f32 {
        share(self.chuckhole, self.seen)
    }
    /// Share of the seen pixels that are another car.
    pub fn car_share(&self) -> f32 {
        share(self.other_car, self.seen)
    }
}

fn share(n: u32, of: u32) -> f32 {
    if of == 0 { 0.0 } else { n as f32 / of as f32 }
}

/// What lies in `fp` of an rgb8 `w`×`h` frame (a short frame reads as nothing seen).
pub fn under_car(frame: &[u8], w: usize, h: usize, fp: Footprint) -> Under {
    let mut u = Under::default();
    if w == 0 || h == 0 || frame.len() < w * h * 3 {
        return u;
    }
    for y in fp.y0..=fp.y1.min(h - 1) {
        for x in fp.x0..=fp.x1.min(w - 1) {
            let i = (y * w + x) * 3;
            let s = classify([frame[i], frame[i + 1], frame[i + 2]]);
            match s {
                Surface::OwnCar | Surface::Dark => continue,
                Surface::Road => u.road += 1,
                Surface::Grass => u.grass += 1,
                Surface::Kerb => u.kerb += 1,
                Surface::Chuckhole => u.chuckhole += 1,
                Surface::OtherCar => u.other_car += 1,
                Surface::Other => {}
            }
            u.seen += 1;
        }
    }
    u
}

/// How much of a pixel is grass: 1 for the palette's grass (and a kerb's red or white, which
/// count as grass), 0 for road, in between for the blends of a blurred edge (green's excess
/// over red and blue, 102 in the palette, scaled).
pub fn greenness(p: [u8; 3]) -> f32 {
    match classify(p) {
        Surface::Kerb => 1.0,
        Surface::OwnCar | Surface::Dark => 0.0,
        _ => {
            let [r, g, b] = p.map(i32::from);
            ((g - r.max(b)) as f32 / 90.0).clamp(0.0, 1.0)
        }
    }
}

/// The strips beside the car's left and right wheels, from the hull's side (±0.82 units) out
/// to the wheels' outer edge plus `margin_units`, along the wheels' length plus the margin and
/// `ahead_units` more in front: an off-road wheel shows as grass in its side's strip (and with
/// look-ahead, a road edge that the car's straight path meets within that distance).
pub fn side_strips(
    env: EnvKind,
    w: usize,
    h: usize,
    margin_units: f32,
    ahead_units: f32,
) -> [Footprint; 2] {
    let (cx, cy) = env.car_centre(w, h);
    let (ux, uy) = env.px_per_unit(w, h);
    let cl = |v: f32, n: usize| (v.round().max(0.0) as usize).min(n.saturating_sub(1));
    let (inner, outer) = (0.82 * ux, (1.38 + margin_units) * ux);
    let hy = (2.2 + margin_units) * uy;
    let (y0, y1) = (
        cl(cy - hy - ahead_units.max(0.0) * uy, h),
        cl(cy + hy - 1.0, h),
    );
    [
        Footprint {
            x0: cl(cx - outer, w),
            x1: cl(cx - inner - 1.0, w),
            y0,
            y1,
        },
        Footprint {
            x0: cl(cx + inner, w),
            x1: cl(cx + outer - 1.0, w),
            y0,
            y1,
        },
    ]
}

/// Mean greenness of the pixels of `fp` that are not the car's own or dark (0 when none are).
pub fn grass_cover(frame: &[u8], w: usize, h: usize, fp: Footprint) -> f32 {
    if w == 0 || h == 0 || frame.len() < w * h * 3 {
        return 0.0;
    }
    let (mut sum, mut n) = (0.0f32, 0u32);
    for y in fp.y0..=fp.y1.min(h - 1) {
        for x in fp.x0..=fp.x1.min(w - 1) {
            let i = (y * w + x) * 3;
            let p = [frame[i], frame[i + 1], frame[i + 2]];
            if matches!(classify(p), Surface::OwnCar | Surface::Dark) {
                continue;
            }
            sum += greenness(p);
            n += 1;
        }
    }
    if n == 0 { 0.0 } else { sum / n as f32 }
}

/// How far the ground moved between `prev` and `next` (rgb8, `w`×`h`), in pixels (dx, dy):
/// `next(x, y) ≈ prev(x − dx, y − dy)`; forward motion moves the ground down the view (dy > 0).
/// Found by the smallest mean absolute difference over shifts dx ∈ −3..=3, dy ∈ −2..=max_dy of
/// the green and luminance signal, outside the car's rows; refined to a tenth of a pixel by a
/// parabola through the best dy and its neighbours. `None` when the frames are too flat to tell
/// (no texture: a straight road with no grass in view) or of the wrong size.
pub fn ground_shift(
    prev: &[u8],
    next: &[u8],
    w: usize,
    h: usize,
    env: EnvKind,
    max_dy: i32,
) -> Option<(f32, f32)> {
    let n = w * h;
    if w < 16 || h < 16 || prev.len() < n * 3 || next.len() < n * 3 {
        return None;
    }
    let sig = |f: &[u8]| -> Vec<i32> {
        (0..n)
            .map(|i| {
                let (r, g, b) = (f[3 * i] as i32, f[3 * i + 1] as i32, f[3 * i + 2] as i32);
                2 * g + r - b
            })
            .collect()
    };
    let (a, b) = (sig(prev), sig(next));
    let car = footprint(env, w, h, 1.0);
    let max_dy = max_dy.max(1);
    let m = 3i32;
    // Rows compared: inside the frame for every shift, the car's rows left out.
    let y_lo = (max_dy + 1) as usize;
    let y_hi = h - 3;
    let score = |dx: i32, dy: i32| -> Option<f64> {
        let (mut s, mut cnt) = (0i64, 0i64);
        for y in y_lo..y_hi {
            if y >= car.y0 && y <= car.y1 {
                continue;
            }
            let py = y as i32 - dy;
            for x in m as usize..w - m as usize {
                let px = x as i32 - dx;
                s += i64::from((b[y * w + x] - a[py as usize * w + px as usize]).abs());
                cnt += 1;
            }
        }
        (cnt > 0).then(|| s as f64 / cnt as f64)
    };
    let dys: Vec<i32> = (-2..=max_dy).collect();
    let mut grid = Vec::new();
    for &dy in &dys {
        for dx in -m..=m {
            grid.push((dx, dy, score(dx, dy)?));
        }
    }
    let (bdx, bdy, best) = grid.iter().copied().min_by(|p, q| p.2.total_cmp(&q.2))?;
    let worst = grid.iter().map(|p| p.2).fold(f64::MIN, f64::max);
    // Texture check: the best shift must explain clearly more than the worst.
    if worst - best < 0.5 || worst < 1e-9 {
        return None;
    }
    let at = |dy: i32| grid.iter().find(|p| p.0 == bdx && p.1 == dy).map(|p| p.2);
    let mut fy = bdy as f32;
    if let (Some(l), Some(r)) = (at(bdy - 1), at(bdy + 1)) {
        let den = l - 2.0 * best + r;
        if den > 1e-9 {
            fy += (0.5 * (l - r) / den).clamp(-0.5, 0.5) as f32;
        }
    }
    Some((bdx as f32, fy))
}

#[cfg(test)]
mod tests {
    use super::*;

    const GRASS: [u8; 3] = [102, 204, 102];
    const CHECK: [u8; 3] = [102, 230, 102];
    const ROAD: [u8; 3] = [102, 102, 102];
    const CAR: [u8; 3] = [204, 0, 0];

    #[test]
    fn palette_colours_classify() {
        assert_eq!(classify(GRASS), Surface::Grass);
        assert_eq!(classify(CHECK), Surface::Grass);
        assert_eq!(classify(ROAD), Surface::Road);
        assert_eq!(classify([107, 107, 107]), Surface::Road);
        assert_eq!(classify([255, 0, 0]), Surface::Kerb);
        assert_eq!(classify([255, 255, 255]), Surface::Kerb);
        assert_eq!(classify(CAR), Surface::OwnCar);
        assert_eq!(classify([0, 0, 204]), Surface::OtherCar);
        assert_eq!(classify([255, 153, 0]), Surface::Chuckhole);
        assert_eq!(classify([0, 0, 0]), Surface::Dark);
        assert_eq!(
            classify([77, 77, 77]),
            Surface::Road,
            "wheel stripe reads as grey"
        );
        // Blurred versions.
        assert_eq!(classify([110, 190, 105]), Surface::Grass);
        assert_eq!(classify([200, 140, 40]), Surface::Chuckhole);
        assert_eq!(classify([40, 40, 170]), Surface::OtherCar);
    }

    #[test]
    fn footprint_sits_where_the_car_is_drawn() {
        let f = footprint(EnvKind::Cr, 84, 84, 0.0);
        // ±1.38 units · 1.36 px across, ±2.2 · 1.94 along, around (42, 72).
        assert!(
            (39..=40).contains(&f.x0) && (43..=44).contains(&f.x1),
            "{f:?}"
        );
        assert!(
            (67..=68).contains(&f.y0) && (75..=76).contains(&f.y1),
            "{f:?}"
        );
        let o = footprint(EnvKind::Ocr, 128, 128, 0.0);
        assert!(
            (60..=62).contains(&o.x0) && (65..=67).contains(&o.x1),
            "{o:?}"
        );
        assert!(
            (89..=91).contains(&o.y0) && (100..=102).contains(&o.y1),
            "{o:?}"
        );
        assert_eq!(EnvKind::from_name("ObstCarRacing-v0"), Some(EnvKind::Ocr));
        assert_eq!(EnvKind::from_name("CarRacing-v0"), Some(EnvKind::Cr));
        assert_eq!(EnvKind::from_name("mars"), None);
    }

    /// Grass with checker squares, a vertical road, shifted down by `shift` rows.
    fn world(w: usize, h: usize, road: std::ops::Range<usize>, shift: usize) -> Vec<u8> {
        let mut f = vec![0u8; w * h * 3];
        for y in 0..h {
            for x in 0..w {
                let yy = y + 1000 - shift;
                let p = if road.contains(&x) {
                    ROAD
                } else if ((x / 11) + (yy / 13)).is_multiple_of(2) {
                    CHECK
                } else {
                    GRASS
                };
                f[(y * w + x) * 3..][..3].copy_from_slice(&p);
            }
        }
        f
    }

    #[test]
    fn under_the_car_road_and_grass() {
        let fp = footprint(EnvKind::Cr, 84, 84, 0.3);
        let on = under_car(&world(84, 84, 30..54, 0), 84, 84, fp);
        assert!(on.seen > 20 && on.grass_share() == 0.0, "{on:?}");
        let off = under_car(&world(84, 84, 0..41, 0), 84, 84, fp);
        assert!(off.grass_share() > 0.3, "{off:?}");
        assert_eq!(under_car(&[], 84, 84, fp), Under::default());
        // The side strips: grass on the right only when the road ends left of the car.
        let [l, r] = side_strips(EnvKind::Cr, 84, 84, 0.3, 0.0);
        assert!(l.x1 < 42 && r.x0 > 42, "{l:?} {r:?}");
        let f = world(84, 84, 0..43, 0);
        assert_eq!(grass_cover(&f, 84, 84, l), 0.0);
        assert!(grass_cover(&f, 84, 84, r) > 0.5);
        assert!(
            (greenness([102, 153, 102]) - 51.0 / 90.0).abs() < 1e-6,
            "half blend"
        );
        assert_eq!(greenness(ROAD), 0.0);
        assert_eq!(greenness(GRASS), 1.0);
    }

    #[test]
    fn look_ahead_sees_the_road_end_before_the_wheels_reach_it() {
        // On the road at the car's rows; from 8 rows above the hull's front edge up, grass
        // lies right of column 42, the car's centre (the road bends left ahead).
        let (_, cy) = EnvKind::Cr.car_centre(84, 84);
        let (_, uy) = EnvKind::Cr.px_per_unit(84, 84);
        let bend = (cy - 2.2 * uy - 8.0).round() as usize;
        let mut f = world(84, 84, 30..54, 0);
        let grass = world(84, 84, 0..0, 0);
        for y in 0..bend {
            for x in 43..84 {
                let i = (y * 84 + x) * 3;
                f[i..i + 3].copy_from_slice(&grass[i..i + 3]);
            }
        }
        let right =
            |ahead: f32| grass_cover(&f, 84, 84, side_strips(EnvKind::Cr, 84, 84, 0.3, ahead)[1]);
        assert_eq!(right(0.0), 0.0, "the wheels are on the road");
        assert!(right(12.0) > 0.35, "{}", right(12.0));
        let [l, _] = side_strips(EnvKind::Cr, 84, 84, 0.3, 12.0);
        assert_eq!(
            grass_cover(&f, 84, 84, l),
            0.0,
            "the left side stays on the road"
        );
        // Negative look-ahead reads as none.
        assert_eq!(
            side_strips(EnvKind::Cr, 84, 84, 0.3, -5.0),
            side_strips(EnvKind::Cr, 84, 84, 0.3, 0.0)
        );
    }

    #[test]
    fn ground_shift_reads_the_motion() {
        for s in [0usize, 1, 3, 5] {
            let a = world(84, 84, 30..54, 0);
            let b = world(84, 84, 30..54, s);
            let (dx, dy) = ground_shift(&a, &b, 84, 84, EnvKind::Cr, 6).expect("texture");
            assert!(
                (dy - s as f32).abs() < 0.3 && dx.abs() < 0.5,
                "{s}: {dx} {dy}"
            );
        }
        let flat = vec![100u8; 84 * 84 * 3];
        assert_eq!(ground_shift(&flat, &flat, 84, 84, EnvKind::Cr, 6), None);
    }
}
