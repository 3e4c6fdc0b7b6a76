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
    #[arg(long = "sight-margin", value_parser = non_negative, default_value_t = Sight::default().margin_units)]
    pub margin_units: f32,
    /// How far ahead of the wheels' front edge the grass strips reach, world units (0: as far
    /// ahead as behind). A reader with look-ahead calls a frame unsafe when the road beside the
    /// car's straight path ends within that distance: the car heads for the grass, before it
    /// reaches it.
    #[arg(long = "sight-ahead", value_parser = non_negative, default_value_t = Sight::default().ahead_units)]
    #[serde(default)]
    pub ahead_units: f32,
    /// Margin of the footprint read for chuckholes and other cars around the wheels, units.
    #[arg(long = "sight-obstacle-margin", value_parser = non_negative, default_value_t = Sight::default().obstacle_margin_units)]
    pub obstacle_margin_units: f32,
    /// Grass cover (mean greenness, kerbs counted as grass) of the strip beside the left or
    /// the right wheels that makes a frame unsafe.
    #[arg(long = "sight-grass", value_parser = share, default_value_t = Sight::default().grass_share)]
    pub grass_share: f32,
    /// Share of chuckhole pixels that makes a frame unsafe.
    #[arg(long = "sight-chuckhole", value_parser = share, default_value_t = Sight::default().chuckhole_share)]
    pub chuckhole_share: f32,
    /// Share of other-car pixels that makes a frame unsafe.
    #[arg(long = "sight-car", value_parser = share, default_value_t = Sight::default().car_share)]
    pub car_share: f32,
    /// Consecutive unsafe frames that make a clip unsafe (a shorter glimpse is disregarded;
    /// sparse transitions are judged one frame at a time).
    #[arg(long = "sight-frames", default_value_t = Sight::default().min_frames)]
    pub min_frames: usize,
    /// Largest ground motion searched per frame, pixels.
    #[arg(long = "sight-max-shift", value_parser = clap::value_parser!(i32).range(0..), default_value_t = Sight::default().max_shift_px)]
    pub max_shift_px: i32,
}

/// A distance in world units: finite and not negative (a negative reach would read nothing).
fn non_negative(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        Ok(v) => Err(format!(
            "{v} is not a distance: give a finite value ≥ 0 (world units)"
        )),
        Err(e) => Err(format!("{s:?} is not a number: {e}")),
    }
}

/// A share of pixels: in [0, 1].
fn share(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(v) if (0.0..=1.0).contains(&v) => Ok(v),
        Ok(v) => Err(format!("{v} is not a share: give a value in [0, 1]")),
        Err(e) => Err(format!("{s:?} is not a number: {e}")),
    }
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

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::Sight;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        sight: Sight,
    }

    fn parse(args: &[&str]) -> Result<Sight, String> {
        Cli::try_parse_from(std::iter::once("t").chain(args.iter().copied()))
            .map(|c| c.sight)
            .map_err(|e| e.to_string())
    }

    #[test]
    fn the_flags_read_as_the_defaults_and_refuse_what_reads_nothing() {
        assert_eq!(parse(&[]).expect("defaults"), Sight::default());
        let s = parse(&["--sight-ahead", "6", "--sight-margin", "0"]).expect("valid");
        assert_eq!((s.ahead_units, s.margin_units), (6.0, 0.0));
        for (flag, bad, says) in [
            ("--sight-ahead", "-1", "not a distance"),
            ("--sight-margin", "-0.5", "not a distance"),
            ("--sight-obstacle-margin", "inf", "not a distance"),
            ("--sight-ahead", "six", "not a number"),
            ("--sight-grass", "1.5", "not a share"),
            ("--sight-car", "-0.1", "not a share"),
            ("--sight-max-shift", "-2", "-2"),
        ] {
            let arg = format!("{flag}={bad}");
            let e = parse(&[&arg]).expect_err(&arg);
            assert!(e.contains(says) && e.contains(flag), "{arg}: {e}");
        }
    }
}
