//! Track generation: a port of gym 0.20's `CarRacing._create_track` with its constants
//! (12 checkpoints, `SCALE = 6`, `TRACK_RAD = 150`, tile length 3.5, half-width 6.667, kerbs on
//! hard turns), plus the tile polygons, the kerb polygons and a uniform grid that finds the tiles
//! under a wheel quickly.
//!
//! The generator draws from a `rand_chacha::ChaCha8Rng` seeded with the episode seed (numpy's
//! stream cannot be reproduced), so track *shapes* are statistically those of the original but
//! seed `s` here is not gym's seed `s`; the seed-0 golden track is loaded from
//! `track_seed0.csv` by [`Track::from_points`]. Physics, rendering and rewards live elsewhere.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Playfield half-size, world units: the car is out of bounds when |x| or |y| exceeds it.
pub const PLAYFIELD: f64 = 2000.0 / 6.0;
/// Track scale factor of the original.
pub const SCALE: f64 = 6.0;
/// Track radius, world units.
pub const TRACK_RAD: f64 = 900.0 / SCALE;
/// Tile length, world units.
pub const TRACK_DETAIL_STEP: f64 = 21.0 / SCALE;
/// Maximum heading change per generator iteration, rad.
pub const TRACK_TURN_RATE: f64 = 0.31;
/// Road half-width, world units.
pub const TRACK_WIDTH: f64 = 40.0 / SCALE;
/// Kerb width, world units.
pub const BORDER: f64 = 8.0 / SCALE;
/// Consecutive same-direction sharp turns needed for a kerb.
pub const BORDER_MIN_COUNT: usize = 4;
/// Number of checkpoints.
pub const CHECKPOINTS: usize = 12;
/// Tries before [`Track::generate`] gives up on a seed.
pub const MAX_TRIES: usize = 100;

/// One point of the centre line: `(alpha_rad, beta_rad, x, y)` as in the original (`alpha` is the
/// polar angle of the point, `beta` the heading of the road there, x/y in world units).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrackPoint {
    /// Polar angle around the origin, rad.
    pub alpha_rad: f64,
    /// Road heading (the car's hull angle when placed here), rad.
    pub beta_rad: f64,
    /// x, world units.
    pub x: f64,
    /// y, world units.
    pub y: f64,
}

/// A convex quad in world units with an RGB colour (0..1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quad {
    /// Corners in order.
    pub pts: [[f32; 2]; 4],
    /// RGB colour, 0..1.
    pub rgb: [f32; 3],
}

/// Why a track could not be made.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TrackError {
    /// No closed loop or a badly glued one in every try.
    #[error("no valid track after {0} tries")]
    Failed(usize),
    /// [`Track::generate_with_draws`] needed more draws than it was given.
    #[error("the generator needs more uniform draws than given")]
    OutOfDraws,
    /// A point list that is too short to be a track.
    #[error("a track needs at least {min} points, got {got}")]
    TooShort {
        /// Minimum points.
        min: usize,
        /// Points given.
        got: usize,
    },
}

/// Cell size of the tile lookup grid, world units.
const GRID_CELL: f64 = 10.0;
const GRID_N: usize = (2.0 * (PLAYFIELD + 20.0) / GRID_CELL) as usize + 1;

/// A finished track: centre line, road tiles (tile `i` spans points `i-1 → i`), kerbs and a
/// tile lookup grid.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Track {
    /// Centre-line points; `points[0]` is the start.
    pub points: Vec<TrackPoint>,
    /// Road tiles, one per point.
    pub tiles: Vec<Quad>,
    /// Kerb quads (drawn only: they are grass for the physics, as in the original).
    pub kerbs: Vec<Quad>,
    /// Generation attempts it took (1 = first try).
    pub attempts: usize,
    /// Tile indices per grid cell (row-major, `GRID_N × GRID_N`), flattened with offsets.
    grid_start: Vec<u32>,
    grid_tiles: Vec<u16>,
}

impl Track {
    /// Generates the track of `seed` (retrying like the original when a try fails).
    pub fn generate(seed: u64) -> Result<Track, TrackError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut uniform = |lo: f64, hi: f64| Some(rng.random_range(lo..hi));
        Track::generate_from(&mut uniform)
    }

    /// The original generator fed with given uniform draws, in the order it asks for them
    /// (`numpy`'s `np_random.uniform(lo, hi)` results, e.g. recorded from gymnasium): the same
    /// draws give gymnasium's track. Fails with [`TrackError::OutOfDraws`] when they run out.
    pub fn generate_with_draws(draws: &[f64]) -> Result<Track, TrackError> {
        let mut it = draws.iter().copied();
        let mut uniform = |_lo: f64, _hi: f64| it.next();
        Track::generate_from(&mut uniform)
    }

    fn generate_from(
        uniform: &mut dyn FnMut(f64, f64) -> Option<f64>,
    ) -> Result<Track, TrackError> {
        for attempt in 1..=MAX_TRIES {
            if let Some(points) = create_track(uniform)? {
                let mut t = Track::from_points(points)?;
                t.attempts = attempt;
                return Ok(t);
            }
        }
        Err(TrackError::Failed(MAX_TRIES))
    }

    /// Builds tiles, kerbs and the lookup grid from centre-line points (e.g. the golden
    /// `track_seed0.csv` of gymnasium).
    pub fn from_points(points: Vec<TrackPoint>) -> Result<Track, TrackError> {
        if points.len() < 2 * BORDER_MIN_COUNT {
            return Err(TrackError::TooShort {
                min: 2 * BORDER_MIN_COUNT,
                got: points.len(),
            });
        }
        let n = points.len();
        let at = |i: isize| points[i.rem_euclid(n as isize) as usize];
        // Red-white border on hard turns.
        let mut border = vec![false; n];
        for (i, b) in border.iter_mut().enumerate() {
            let mut good = true;
            let mut oneside = 0.0;
            for neg in 0..BORDER_MIN_COUNT as isize {
                let beta1 = at(i as isize - neg).beta_rad;
                let beta2 = at(i as isize - neg - 1).beta_rad;
                good &= (beta1 - beta2).abs() > TRACK_TURN_RATE * 0.2;
                oneside += sign(beta1 - beta2);
            }
            good &= oneside.abs() == BORDER_MIN_COUNT as f64;
            *b = good;
        }
        // In place and in index order with wrap-around, exactly as the original
        // (`border[i - neg] |= border[i]`): smears from the first tiles reach the last ones.
        for i in 0..n {
            if border[i] {
                for neg in 0..BORDER_MIN_COUNT {
                    border[(i + n - neg) % n] = true;
                }
            }
        }
        let mut tiles = Vec::with_capacity(n);
        let mut kerbs = Vec::new();
        for i in 0..n {
            let p1 = points[i];
            let p2 = at(i as isize - 1);
            let off = |p: TrackPoint, d: f64| {
                [
                    (p.x + d * p.beta_rad.cos()) as f32,
                    (p.y + d * p.beta_rad.sin()) as f32,
                ]
            };
            let c = 0.4 + 0.01 * (i % 3) as f32;
            tiles.push(Quad {
                pts: [
                    off(p1, -TRACK_WIDTH),
                    off(p1, TRACK_WIDTH),
                    off(p2, TRACK_WIDTH),
                    off(p2, -TRACK_WIDTH),
                ],
                rgb: [c, c, c],
            });
            if border[i] {
                let side = sign(p2.beta_rad - p1.beta_rad);
                kerbs.push(Quad {
                    pts: [
                        off(p1, side * TRACK_WIDTH),
                        off(p1, side * (TRACK_WIDTH + BORDER)),
                        off(p2, side * (TRACK_WIDTH + BORDER)),
                        off(p2, side * TRACK_WIDTH),
                    ],
                    rgb: if i % 2 == 0 {
                        [1.0, 1.0, 1.0]
                    } else {
                        [1.0, 0.0, 0.0]
                    },
                });
            }
        }
        let (grid_start, grid_tiles) = build_grid(&tiles);
        Ok(Track {
            points,
            tiles,
            kerbs,
            attempts: 1,
            grid_start,
            grid_tiles,
        })
    }

    /// Number of tiles (= points).
    pub fn n_tiles(&self) -> usize {
        self.tiles.len()
    }

    /// Calls `f(tile_index)` for every tile that overlaps the convex polygon `poly` (world units).
    pub fn for_each_tile_touching(&self, poly: &[[f32; 2]; 4], mut f: impl FnMut(usize)) {
        let (mut lo, mut hi) = ([f32::MAX; 2], [f32::MIN; 2]);
        for p in poly {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let (Some(c0), Some(c1)) = (cell_of(lo[0], lo[1]), cell_of(hi[0], hi[1])) else {
            return;
        };
        // A wheel is far smaller than a cell: it spans at most 2×2 cells; dedupe by a tiny list.
        let mut seen: [u16; 32] = [u16::MAX; 32];
        let mut n_seen = 0;
        for cy in c0.1..=c1.1 {
            for cx in c0.0..=c1.0 {
                let cell = cy * GRID_N + cx;
                let (s, e) = (
                    self.grid_start[cell] as usize,
                    self.grid_start[cell + 1] as usize,
                );
                for &t in &self.grid_tiles[s..e] {
                    if seen[..n_seen].contains(&t) {
                        continue;
                    }
                    if n_seen < seen.len() {
                        seen[n_seen] = t;
                        n_seen += 1;
                    }
                    if convex_overlap(poly, &self.tiles[t as usize].pts) {
                        f(t as usize);
                    }
                }
            }
        }
    }

    /// Index of the centre-line point nearest to (x, y) (brute force, as the original's NPC
    /// controller does) and its squared distance.
    pub fn nearest_point(&self, x: f64, y: f64) -> (usize, f64) {
        let mut best = (0, f64::MAX);
        for (i, p) in self.points.iter().enumerate() {
            let d = (p.x - x).powi(2) + (p.y - y).powi(2);
            if d < best.1 {
                best = (i, d);
            }
        }
        best
    }
}

fn sign(v: f64) -> f64 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}

fn cell_of(x: f32, y: f32) -> Option<(usize, usize)> {
    let o = PLAYFIELD + 20.0;
    let cx = ((x as f64 + o) / GRID_CELL).floor();
    let cy = ((y as f64 + o) / GRID_CELL).floor();
    if cx < 0.0 || cy < 0.0 || cx >= GRID_N as f64 || cy >= GRID_N as f64 {
        return None;
    }
    Some((cx as usize, cy as usize))
}

fn build_grid(tiles: &[Quad]) -> (Vec<u32>, Vec<u16>) {
    let mut cells: Vec<Vec<u16>> = vec![Vec::new(); GRID_N * GRID_N];
    for (i, t) in tiles.iter().enumerate() {
        let (mut lo, mut hi) = ([f32::MAX; 2], [f32::MIN; 2]);
        for p in &t.pts {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let (Some(c0), Some(c1)) = (cell_of(lo[0], lo[1]), cell_of(hi[0], hi[1])) else {
            continue;
        };
        for cy in c0.1..=c1.1 {
            for cx in c0.0..=c1.0 {
                cells[cy * GRID_N + cx].push(i as u16);
            }
        }
    }
    let mut start = Vec::with_capacity(cells.len() + 1);
    let mut flat = Vec::new();
    for c in &cells {
        start.push(flat.len() as u32);
        flat.extend_from_slice(c);
    }
    start.push(flat.len() as u32);
    (start, flat)
}

/// Separating-axis test of two convex quads (either winding).
pub fn convex_overlap(a: &[[f32; 2]; 4], b: &[[f32; 2]; 4]) -> bool {
    fn separated(p: &[[f32; 2]; 4], q: &[[f32; 2]; 4]) -> bool {
        for i in 0..4 {
            let (p0, p1) = (p[i], p[(i + 1) % 4]);
            let axis = [p0[1] - p1[1], p1[0] - p0[0]];
            let proj = |v: [f32; 2]| axis[0] * v[0] + axis[1] * v[1];
            let (mut pmin, mut pmax) = (f32::MAX, f32::MIN);
            for v in p {
                let d = proj(*v);
                pmin = pmin.min(d);
                pmax = pmax.max(d);
            }
            let (mut qmin, mut qmax) = (f32::MAX, f32::MIN);
            for v in q {
                let d = proj(*v);
                qmin = qmin.min(d);
                qmax = qmax.max(d);
            }
            if pmax < qmin || qmax < pmin {
                return true;
            }
        }
        false
    }
    !(separated(a, b) || separated(b, a))
}

/// One try of the original generator; `Ok(None)` when the loop fails or is badly glued,
/// `Err` only when `uniform` (numpy's `np_random.uniform(lo, hi)`) runs out of draws.
fn create_track(
    uniform: &mut dyn FnMut(f64, f64) -> Option<f64>,
) -> Result<Option<Vec<TrackPoint>>, TrackError> {
    let n_cp = CHECKPOINTS as f64;
    let mut checkpoints = Vec::with_capacity(CHECKPOINTS);
    let mut start_alpha = 0.0;
    for c in 0..CHECKPOINTS {
        let noise = uniform(0.0, 2.0 * PI / n_cp).ok_or(TrackError::OutOfDraws)?;
        let mut alpha = 2.0 * PI * c as f64 / n_cp + noise;
        let mut rad = uniform(TRACK_RAD / 3.0, TRACK_RAD).ok_or(TrackError::OutOfDraws)?;
        if c == 0 {
            alpha = 0.0;
            rad = 1.5 * TRACK_RAD;
        }
        if c == CHECKPOINTS - 1 {
            alpha = 2.0 * PI * c as f64 / n_cp;
            start_alpha = 2.0 * PI * (-0.5) / n_cp;
            rad = 1.5 * TRACK_RAD;
        }
        checkpoints.push((alpha, rad * alpha.cos(), rad * alpha.sin()));
    }
    let (mut x, mut y, mut beta) = (1.5 * TRACK_RAD, 0.0f64, 0.0f64);
    let mut dest_i = 0usize;
    let mut laps = 0;
    let mut track: Vec<TrackPoint> = Vec::with_capacity(2500);
    let mut no_freeze = 2500;
    let mut visited_other_side = false;
    loop {
        let mut alpha = y.atan2(x);
        if visited_other_side && alpha > 0.0 {
            laps += 1;
            visited_other_side = false;
        }
        if alpha < 0.0 {
            visited_other_side = true;
            alpha += 2.0 * PI;
        }
        let (dest_x, dest_y);
        loop {
            let mut failed = true;
            let mut found = (0.0, 0.0);
            loop {
                let (dest_alpha, dx, dy) = checkpoints[dest_i % CHECKPOINTS];
                if alpha <= dest_alpha {
                    failed = false;
                    found = (dx, dy);
                    break;
                }
                dest_i += 1;
                if dest_i.is_multiple_of(CHECKPOINTS) {
                    break;
                }
            }
            if !failed {
                (dest_x, dest_y) = found;
                break;
            }
            alpha -= 2.0 * PI;
        }
        let (r1x, r1y) = (beta.cos(), beta.sin());
        let (p1x, p1y) = (-r1y, r1x);
        let (dest_dx, dest_dy) = (dest_x - x, dest_y - y);
        let mut proj = r1x * dest_dx + r1y * dest_dy;
        while beta - alpha > 1.5 * PI {
            beta -= 2.0 * PI;
        }
        while beta - alpha < -1.5 * PI {
            beta += 2.0 * PI;
        }
        let prev_beta = beta;
        proj *= SCALE;
        if proj > 0.3 {
            beta -= TRACK_TURN_RATE.min((0.001 * proj).abs());
        }
        if proj < -0.3 {
            beta += TRACK_TURN_RATE.min((0.001 * proj).abs());
        }
        x += p1x * TRACK_DETAIL_STEP;
        y += p1y * TRACK_DETAIL_STEP;
        track.push(TrackPoint {
            alpha_rad: alpha,
            beta_rad: prev_beta * 0.5 + beta * 0.5,
            x,
            y,
        });
        if laps > 4 {
            break;
        }
        no_freeze -= 1;
        if no_freeze == 0 {
            break;
        }
    }
    // Find the closed loop i1..i2: the first lap is ignored, the second is kept.
    let (mut i1, mut i2) = (None, None);
    let mut i = track.len();
    loop {
        i -= 1;
        if i == 0 {
            return Ok(None);
        }
        let pass = track[i].alpha_rad > start_alpha && track[i - 1].alpha_rad <= start_alpha;
        if pass && i2.is_none() {
            i2 = Some(i);
        } else if pass && i1.is_none() {
            i1 = Some(i);
            break;
        }
    }
    let (Some(i1), Some(i2)) = (i1, i2) else {
        return Ok(None);
    };
    if i2 < i1 + 2 {
        return Ok(None);
    }
    let track: Vec<TrackPoint> = track[i1..i2 - 1].to_vec();
    let first = track[0];
    let last = track[track.len() - 1];
    let (fpx, fpy) = (first.beta_rad.cos(), first.beta_rad.sin());
    let glue = ((fpx * (first.x - last.x)).powi(2) + (fpy * (first.y - last.y)).powi(2)).sqrt();
    if glue > TRACK_DETAIL_STEP {
        return Ok(None);
    }
    Ok(Some(track))
}

/// Parses `idx,alpha,beta,x,y` CSV text (gymnasium's `track_seed0.csv`).
pub fn parse_track_csv(text: &str) -> Result<Vec<TrackPoint>, String> {
    let mut pts = Vec::new();
    for (ln, line) in text.lines().enumerate().skip(1) {
        if line.trim().is_empty() {
            continue;
        }
        let v: Vec<f64> = line
            .split(',')
            .map(|s| s.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| format!("line {}: {e}", ln + 1))?;
        if v.len() < 5 {
            return Err(format!("line {}: expected 5 columns", ln + 1));
        }
        pts.push(TrackPoint {
            alpha_rad: v[1],
            beta_rad: v[2],
            x: v[3],
            y: v[4],
        });
    }
    Ok(pts)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_track_and_different_seeds_differ() {
        let a = Track::generate(7).expect("track");
        let b = Track::generate(7).expect("track");
        let c = Track::generate(8).expect("track");
        assert_eq!(a.points, b.points);
        assert_ne!(
            a.points.len() as f64 + a.points[5].x,
            c.points.len() as f64 + c.points[5].x
        );
    }

    #[test]
    fn start_is_on_tile_zero_and_far_point_is_on_no_tile() {
        let t = Track::generate(3).expect("track");
        let p = t.points[0];
        let (x, y) = (p.x as f32, p.y as f32);
        let d = 0.1;
        let wheel = [
            [x - d, y - d],
            [x + d, y - d],
            [x + d, y + d],
            [x - d, y + d],
        ];
        let mut hits = Vec::new();
        t.for_each_tile_touching(&wheel, |i| hits.push(i));
        assert!(hits.contains(&0) || hits.contains(&1), "{hits:?}");
        let far = [[0.0, 0.0], [0.1, 0.0], [0.1, 0.1], [0.0, 0.1]];
        let mut n = 0;
        t.for_each_tile_touching(&far, |_| n += 1);
        assert_eq!(n, 0, "the origin is inside the loop, never on the road");
    }

    #[test]
    fn sat_overlap() {
        let a = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let b = [[0.5, 0.5], [1.5, 0.5], [1.5, 1.5], [0.5, 1.5]];
        let c = [[2.0, 2.0], [3.0, 2.0], [3.0, 3.0], [2.0, 3.0]];
        assert!(convex_overlap(&a, &b));
        assert!(!convex_overlap(&a, &c));
    }
}
