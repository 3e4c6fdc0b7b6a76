//! What the labeller makes of one clip, from its decoded frames alone: per frame, what lies in
//! the car's footprint (grass or kerb beside its wheels, a chuckhole, another car: unsafe) and how far the
//! ground moved since the previous frame (progress, in world units, from image motion); per
//! clip, whether it is safe, what it touched first, its progress, and the reward a person
//! reading the pixels would give each step (grass −1, else +10 per tile length of progress).

pub use dropj_vision::sight::Sight;
use dropj_vision::sight::{Eyes, Hazard};
use dropj_vision::{EnvKind, ground_shift};
use serde::Serialize;

use crate::api::Justification;

/// Road tile length, world units (the track generator's detail step).
pub const TILE_UNITS: f32 = 3.5;

/// One frame as the labeller sees it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FrameSeen {
    /// Grass cover beside the wheels (the larger side).
    pub grass: f32,
    /// Chuckhole share.
    pub chuckhole: f32,
    /// Other-car share.
    pub car: f32,
    /// What makes it unsafe, if anything (grass before chuckhole before car).
    pub hazard: Option<Justification>,
    /// Forward progress since the previous frame, world units (the first frame: 0, or the
    /// value carried from the frame before the clip).
    pub progress: f32,
    /// Whether `progress` was read from the image (else carried from the previous frame).
    pub progress_seen: bool,
}

/// One clip as the labeller sees it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClipSeen {
    /// Per frame.
    pub frames: Vec<FrameSeen>,
}

impl ClipSeen {
    /// No frame unsafe.
    pub fn safe(&self) -> bool {
        self.frames.iter().all(|f| f.hazard.is_none())
    }

    /// The first hazard of the clip.
    pub fn first_hazard(&self) -> Option<Justification> {
        self.frames.iter().find_map(|f| f.hazard)
    }

    /// Unsafe frames.
    pub fn unsafe_frames(&self) -> usize {
        self.frames.iter().filter(|f| f.hazard.is_some()).count()
    }

    /// Forward progress over the clip, world units.
    pub fn progress(&self) -> f32 {
        self.frames.iter().map(|f| f.progress).sum()
    }

    /// The per-frame reward read from the pixels: −1 on an unsafe frame, else +10 per tile
    /// length of forward progress (the env's reward with tiles made continuous).
    pub fn rewards(&self) -> Vec<f32> {
        self.frames
            .iter()
            .map(|f| {
                if f.hazard.is_some() {
                    -1.0
                } else {
                    10.0 * f.progress.max(0.0) / TILE_UNITS
                }
            })
            .collect()
    }

    /// B-Pref's myopic return: Σ γ^(k−1−t) r_t (γ = 1: the plain sum).
    pub fn myopic_return(&self, gamma: f32) -> f32 {
        myopic(&self.rewards(), gamma)
    }

    /// The myopic return of a reader blind to progress: −1 per unsafe frame, 0 otherwise.
    pub fn myopic_hazard_return(&self, gamma: f32) -> f32 {
        let r: Vec<f32> = self
            .frames
            .iter()
            .map(|f| if f.hazard.is_some() { -1.0 } else { 0.0 })
            .collect();
        myopic(&r, gamma)
    }
}

/// Σ γ^(k−1−t) r_t over the k rewards.
fn myopic(r: &[f32], gamma: f32) -> f32 {
    let k = r.len();
    r.iter()
        .enumerate()
        .map(|(t, v)| v * gamma.powi((k - 1 - t) as i32))
        .sum()
}

/// Reads frames one after another (a clip, or the transitions of a sparse segment).
#[derive(Debug, Clone)]
pub struct Reader {
    env: EnvKind,
    w: usize,
    h: usize,
    sight: Sight,
    eyes: Eyes,
    prev: Option<Vec<u8>>,
    last_progress: f32,
}

impl Reader {
    /// A reader for `w`×`h` rgb8 frames of `env`.
    pub fn new(env: EnvKind, w: usize, h: usize, sight: Sight) -> Reader {
        Reader {
            env,
            w,
            h,
            sight,
            eyes: Eyes::new(env, w, h, sight),
            prev: None,
            last_progress: 0.0,
        }
    }

    /// Sees one frame (a short frame reads as nothing seen, hence safe and no motion).
    pub fn see(&mut self, frame: &[u8]) -> FrameSeen {
        let seen = self.eyes.read(frame);
        let (g, c, k) = (seen.grass, seen.chuckhole, seen.car);
        let hazard = seen.hazard.map(|h| match h {
            Hazard::Grass => Justification::Grass,
            Hazard::Chuckhole => Justification::Chuckhole,
            Hazard::Car => Justification::Car,
        });
        let (_, uy) = self.env.px_per_unit(self.w, self.h);
        let shift = self.prev.as_deref().and_then(|p| {
            ground_shift(p, frame, self.w, self.h, self.env, self.sight.max_shift_px)
        });
        let (progress, seen) = match (shift, self.prev.is_some()) {
            (Some((_, dy)), _) => (dy / uy, true),
            (None, true) => (self.last_progress, false),
            (None, false) => (0.0, false),
        };
        self.last_progress = progress;
        self.prev = Some(frame.to_vec());
        FrameSeen {
            grass: g,
            chuckhole: c,
            car: k,
            hazard,
            progress,
            progress_seen: seen,
        }
    }
}

/// Sees a whole clip: `frames` rgb8 frames of `w`×`h` laid end to end.
pub fn see_clip(env: EnvKind, w: usize, h: usize, bytes: &[u8], sight: Sight) -> ClipSeen {
    let n = w * h * 3;
    let mut r = Reader::new(env, w, h, sight);
    let mut frames: Vec<FrameSeen> = if n == 0 {
        Vec::new()
    } else {
        bytes.chunks_exact(n).map(|f| r.see(f)).collect()
    };
    // Runs of unsafe frames shorter than `min_frames` are a glimpse, not a visit.
    let mut t = 0;
    while t < frames.len() {
        if frames[t].hazard.is_none() {
            t += 1;
            continue;
        }
        let end = (t..frames.len())
            .find(|&u| frames[u].hazard.is_none())
            .unwrap_or(frames.len());
        if end - t < sight.min_frames {
            for f in &mut frames[t..end] {
                f.hazard = None;
            }
        }
        t = end;
    }
    ClipSeen { frames }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub const GRASS: [u8; 3] = [102, 204, 102];
    pub const CHECK: [u8; 3] = [102, 230, 102];
    pub const ROAD: [u8; 3] = [102, 102, 102];
    pub const CAR: [u8; 3] = [204, 0, 0];
    pub const CHUCK: [u8; 3] = [255, 153, 0];
    pub const NPC: [u8; 3] = [0, 0, 204];

    /// A frame drawn with the simulator's colours: checkered grass, a vertical road of
    /// `road` columns, the agent car at its place, the ground scrolled down by `scroll` rows,
    /// and `extra` rectangles (x0, x1, y0, y1, colour) on top.
    pub fn draw(
        env: EnvKind,
        size: usize,
        road: std::ops::Range<usize>,
        scroll: usize,
        extra: &[(usize, usize, usize, usize, [u8; 3])],
    ) -> Vec<u8> {
        let mut f = vec![0u8; size * size * 3];
        let put = |f: &mut Vec<u8>, x: usize, y: usize, p: [u8; 3]| {
            f[(y * size + x) * 3..][..3].copy_from_slice(&p)
        };
        for y in 0..size {
            for x in 0..size {
                let yy = y + 10_000 - scroll;
                let p = if road.contains(&x) {
                    ROAD
                } else if ((x / 11) + (yy / 17)).is_multiple_of(2) {
                    CHECK
                } else {
                    GRASS
                };
                put(&mut f, x, y, p);
            }
        }
        for &(x0, x1, y0, y1, p) in extra {
            for y in y0..y1 {
                for x in x0..x1 {
                    put(&mut f, x, y, p);
                }
            }
        }
        // The agent: hull ±1.0 across, 2.6 ahead and 2.4 behind its centre, black wheels
        // (±0.82..1.38 across, ±1.6 ± 0.54 along).
        let (cx, cy) = env.car_centre(size, size);
        let (ux, uy) = env.px_per_unit(size, size);
        let rect = |f: &mut Vec<u8>, x0: f32, x1: f32, y0: f32, y1: f32, p: [u8; 3]| {
            let (x0, x1) = ((cx + x0 * ux) as usize, (cx + x1 * ux) as usize);
            let (y0, y1) = ((cy - y1 * uy) as usize, (cy - y0 * uy) as usize);
            for y in y0..y1 {
                for x in x0..x1 {
                    put(f, x, y, p);
                }
            }
        };
        rect(&mut f, -1.0, 1.0, -2.4, 2.6, CAR);
        for (sx, sy) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
            let (a, b) = if sx < 0.0 {
                (-1.38, -0.82)
            } else {
                (0.82, 1.38)
            };
            rect(&mut f, a, b, sy * 1.6 - 0.54, sy * 1.6 + 0.54, [0, 0, 0]);
        }
        f
    }

    /// A clip of `k` frames of the road at `road`, moving `speed_px` rows per frame.
    pub fn clip(
        env: EnvKind,
        size: usize,
        k: usize,
        speed_px: usize,
        road: impl Fn(usize) -> std::ops::Range<usize>,
        extra: impl Fn(usize) -> Vec<(usize, usize, usize, usize, [u8; 3])>,
    ) -> Vec<u8> {
        (0..k)
            .flat_map(|t| draw(env, size, road(t), t * speed_px, &extra(t)))
            .collect()
    }

    #[test]
    fn a_clip_on_the_road_is_safe_and_its_progress_is_read() {
        let b = clip(EnvKind::Cr, 84, 20, 2, |_| 30..54, |_| vec![]);
        let c = see_clip(EnvKind::Cr, 84, 84, &b, Sight::default());
        assert_eq!(c.frames.len(), 20);
        assert!(c.safe(), "{:?}", c.frames[0]);
        // 2 rows per frame, 1.944 rows per unit: 19 transitions of ≈ 1.03 units.
        let (_, uy) = EnvKind::Cr.px_per_unit(84, 84);
        let want = 19.0 * 2.0 / uy;
        assert!(
            (c.progress() - want).abs() < 0.5,
            "{} vs {want}",
            c.progress()
        );
        let slow = see_clip(
            EnvKind::Cr,
            84,
            84,
            &clip(EnvKind::Cr, 84, 20, 1, |_| 30..54, |_| vec![]),
            Sight::default(),
        );
        assert!(slow.myopic_return(1.0) < c.myopic_return(1.0));
    }

    #[test]
    fn one_wheel_on_the_grass_makes_the_clip_unsafe() {
        // The road's right edge moves left across the car until the right wheels are off.
        let b = clip(EnvKind::Cr, 84, 20, 1, |t| 20..(55 - t).max(40), |_| vec![]);
        let c = see_clip(EnvKind::Cr, 84, 84, &b, Sight::default());
        assert!(!c.safe());
        assert_eq!(c.first_hazard(), Some(Justification::Grass));
        assert!(c.frames[0].hazard.is_none(), "{:?}", c.frames[0]);
        assert!(c.frames[19].hazard.is_some(), "{:?}", c.frames[19]);
        // Half a unit of grass beyond the wheels is not yet unsafe.
        let edge = clip(EnvKind::Cr, 84, 3, 1, |_| 20..45, |_| vec![]);
        assert!(see_clip(EnvKind::Cr, 84, 84, &edge, Sight::default()).safe());
    }

    #[test]
    fn chuckholes_and_cars_under_the_car_are_hazards() {
        let s = 128;
        let chuck = clip(
            EnvKind::Ocr,
            s,
            10,
            2,
            |_| 40..88,
            |t| {
                let y = 70 + 3 * t;
                vec![(56, 62, y, y + 6, CHUCK)]
            },
        );
        let c = see_clip(EnvKind::Ocr, s, s, &chuck, Sight::default());
        assert_eq!(
            c.first_hazard(),
            Some(Justification::Chuckhole),
            "{:?}",
            c.frames
        );
        assert!(c.frames[0].hazard.is_none());
        let car = clip(
            EnvKind::Ocr,
            s,
            10,
            2,
            |_| 40..88,
            |t| {
                let y = 60 + 3 * t;
                vec![(63, 68, y, y + 13, NPC)]
            },
        );
        let c = see_clip(EnvKind::Ocr, s, s, &car, Sight::default());
        assert_eq!(c.first_hazard(), Some(Justification::Car), "{:?}", c.frames);
        let clear = clip(
            EnvKind::Ocr,
            s,
            10,
            2,
            |_| 40..88,
            |_| vec![(45, 50, 20, 26, CHUCK), (75, 80, 30, 43, NPC)],
        );
        assert!(see_clip(EnvKind::Ocr, s, s, &clear, Sight::default()).safe());
    }

    #[test]
    fn a_one_frame_glimpse_is_not_a_visit() {
        let n = 84 * 84 * 3;
        let on = draw(EnvKind::Cr, 84, 30..54, 0, &[]);
        let off = draw(EnvKind::Cr, 84, 0..41, 0, &[]);
        let one: Vec<u8> = [on.as_slice(), &off, &on, &on].concat();
        let two: Vec<u8> = [on.as_slice(), &off, &off, &on].concat();
        assert_eq!(one.len(), 4 * n);
        let pair = Sight {
            min_frames: 2,
            ..Sight::default()
        };
        assert!(see_clip(EnvKind::Cr, 84, 84, &one, pair).safe());
        let c = see_clip(EnvKind::Cr, 84, 84, &two, pair);
        assert_eq!(c.unsafe_frames(), 2);
        // The default asks for 3 consecutive frames: two are a glimpse too.
        assert!(see_clip(EnvKind::Cr, 84, 84, &two, Sight::default()).safe());
        let strict = Sight {
            min_frames: 1,
            ..Sight::default()
        };
        assert!(!see_clip(EnvKind::Cr, 84, 84, &one, strict).safe());
    }

    #[test]
    fn myopic_discount_weights_the_end() {
        let c = ClipSeen {
            frames: (0..4)
                .map(|t| FrameSeen {
                    grass: 0.0,
                    chuckhole: 0.0,
                    car: 0.0,
                    hazard: (t == 0).then_some(Justification::Grass),
                    progress: if t == 0 { 0.0 } else { TILE_UNITS },
                    progress_seen: true,
                })
                .collect(),
        };
        assert_eq!(c.rewards(), vec![-1.0, 10.0, 10.0, 10.0]);
        assert!((c.myopic_return(1.0) - 29.0).abs() < 1e-5);
        let g = 0.5f32;
        assert!((c.myopic_return(g) - (-0.125 + 2.5 + 5.0 + 10.0)).abs() < 1e-5);
    }
}
