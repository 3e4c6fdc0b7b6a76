//! What makes a frame unsafe to a reader of its pixels: the grass beside the wheels, a
//! chuckhole or another car in the car's footprint, against the thresholds of a [`Sight`].
//! The synthetic labeller reads its clips with these eyes, and `dropj eval --method
//! pixel-rule` scores the dream's decoded frames with the same ones.

use serde::{Deserialize, Serialize};

use crate::scene::{EnvKind, Footprint, footprint, grass_cover, side_strips, under_car};

/// How a reader (the synthetic labeller, the pixel rule) reads a frame (the shares are of the footprint's non-car pixels).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, clap::Args)]
pub struct Sight {
    /// How far beyond the wheels' outer edge the strips read for grass reach, world units.
    #[arg(long = "sight-margin", default_value_t = Sight::default().margin_units)]
    pub margin_units: f32,
    /// How far ahead of the wheels' front edge the grass strips reach, world units (0: as far
    /// ahead as behind). A reader with look-ahead calls a frame unsafe when the road beside the
    /// car's straight path ends within that distance: the car heads for the grass, before it
    /// reaches it.
    #[arg(long = "sight-ahead", default_value_t = Sight::default().ahead_units)]
    #[serde(default)]
    pub ahead_units: f32,
    /// Margin of the footprint read for chuckholes and other cars around the wheels, units.
    #[arg(long = "sight-obstacle-margin", default_value_t = Sight::default().obstacle_margin_units)]
    pub obstacle_margin_units: f32,
    /// Grass cover (mean greenness, kerbs counted as grass) of the strip beside the left or
    /// the right wheels that makes a frame unsafe.
    #[arg(long = "sight-grass", default_value_t = Sight::default().grass_share)]
    pub grass_share: f32,
    /// Share of chuckhole pixels that makes a frame unsafe.
    #[arg(long = "sight-chuckhole", default_value_t = Sight::default().chuckhole_share)]
    pub chuckhole_share: f32,
    /// Share of other-car pixels that makes a frame unsafe.
    #[arg(long = "sight-car", default_value_t = Sight::default().car_share)]
    pub car_share: f32,
    /// Consecutive unsafe frames that make a clip unsafe (a shorter glimpse is disregarded;
    /// sparse transitions are judged one frame at a time).
    #[arg(long = "sight-frames", default_value_t = Sight::default().min_frames)]
    pub min_frames: usize,
    /// Largest ground motion searched per frame, pixels.
    #[arg(long = "sight-max-shift", default_value_t = Sight::default().max_shift_px)]
    pub max_shift_px: i32,
}

impl Default for Sight {
    fn default() -> Self {
        Sight {
            margin_units: 0.3,
            ahead_units: 0.0,
            obstacle_margin_units: 0.6,
            grass_share: 0.35,
            min_frames: 3,
            chuckhole_share: 0.06,
            car_share: 0.06,
            max_shift_px: 6,
        }
    }
}

/// What a frame shows of a hazard.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Hazard {
    /// Grass (or kerb) beside the wheels.
    Grass,
    /// A chuckhole in the footprint.
    Chuckhole,
    /// Another car in the footprint.
    Car,
}

/// One frame's shares and the hazard they make.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Seen {
    /// Grass cover of the greener wheel strip.
    pub grass: f32,
    /// Share of chuckhole pixels in the footprint.
    pub chuckhole: f32,
    /// Share of other-car pixels in the footprint.
    pub car: f32,
    /// The first hazard over its threshold, in that order (grass, chuckhole, car).
    pub hazard: Option<Hazard>,
}

/// A [`Sight`] with its footprints laid out for `w`×`h` frames of one env.
#[derive(Debug, Clone)]
pub struct Eyes {
    w: usize,
    h: usize,
    sight: Sight,
    fp: Footprint,
    sides: [Footprint; 2],
}

impl Eyes {
    /// Eyes for `w`×`h` rgb8 frames of `env`.
    pub fn new(env: EnvKind, w: usize, h: usize, sight: Sight) -> Eyes {
        Eyes {
            w,
            h,
            sight,
            fp: footprint(env, w, h, sight.obstacle_margin_units),
            sides: side_strips(env, w, h, sight.margin_units, sight.ahead_units),
        }
    }

    /// Reads one frame on its own (no motion, no memory).
    pub fn read(&self, frame: &[u8]) -> Seen {
        let u = under_car(frame, self.w, self.h, self.fp);
        let g = self
            .sides
            .map(|fp| grass_cover(frame, self.w, self.h, fp))
            .into_iter()
            .fold(0.0f32, f32::max);
        let (c, k) = (u.chuckhole_share(), u.car_share());
        let hazard = if g >= self.sight.grass_share {
            Some(Hazard::Grass)
        } else if c >= self.sight.chuckhole_share {
            Some(Hazard::Chuckhole)
        } else if k >= self.sight.car_share {
            Some(Hazard::Car)
        } else {
            None
        };
        Seen {
            grass: g,
            chuckhole: c,
            car: k,
            hazard,
        }
    }
}
