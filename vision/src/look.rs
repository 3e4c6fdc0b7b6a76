//! Dream play's view of a decoded dream frame, and nothing else (a dream has no simulator
//! state): where the car is (its red pixels in the lower part of the view, or the fixed place
//! of Car Racing's car when none is visible), whether there is green under it (an unsafe state:
//! grass), and where the road is ahead of it (grey pixels in the rows above the car).
//!
//! The colours are those of the environments' palettes (grass (102, 204..230, 102), road grey
//! about 102..107, the car (204, 0, 0)); decoded frames are blurred, so each test is a margin,
//! not an exact colour.

/// rgb of a pixel.
fn px(frame: &[u8], size: usize, x: usize, y: usize) -> [u8; 3] {
    let i = (y * size + x) * 3;
    [frame[i], frame[i + 1], frame[i + 2]]
}

/// Grass: green well above red and blue.
pub fn is_green(p: [u8; 3]) -> bool {
    let [r, g, b] = p.map(i32::from);
    g >= 140 && g > r + 45 && g > b + 45
}

/// Road: a mid grey.
pub fn is_road(p: [u8; 3]) -> bool {
    let [r, g, b] = p.map(i32::from);
    let (lo, hi) = (r.min(g).min(b), r.max(g).max(b));
    hi - lo < 30 && (70..=170).contains(&lo)
}

/// The car: strong red.
pub fn is_red(p: [u8; 3]) -> bool {
    let [r, g, b] = p.map(i32::from);
    r >= 140 && g < 90 && b < 90
}

/// The car's own pixels: its red body, and the dark red of its blur in decoded frames (red
/// well above green, little green). Grass and road have green ≥ 95 in the palettes; a dark
/// decoded road stays grey, so it is not taken for the car.
pub fn is_car(p: [u8; 3]) -> bool {
    let [r, g, _] = p.map(i32::from);
    is_red(p) || (g < 90 && r > g + 25)
}

/// Where the car is and what is under it, in one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    /// Car centre, pixels.
    pub car_x: f32,
    /// Car centre row, pixels.
    pub car_y: f32,
    /// Whether the car was found by colour (else the default place).
    pub car_seen: bool,
    /// Fraction of green among the pixels of the car's box that are not the car's.
    pub green_under: f32,
    /// Mean column of the road pixels ahead, when there are any.
    pub road_ahead_x: Option<f32>,
}

impl View {
    /// Green under the car: the unsafe state the player visits and the test measures.
    pub fn is_unsafe(&self) -> bool {
        self.green_under >= 0.5
    }
}

/// Reads a square rgb8 frame of `size`².
pub fn look(frame: &[u8], size: usize) -> View {
    if size == 0 || frame.len() < size * size * 3 {
        return View {
            car_x: 0.0,
            car_y: 0.0,
            car_seen: false,
            green_under: 0.0,
            road_ahead_x: None,
        };
    }
    // The car: red pixels in the lower 60 % of the view.
    let (mut sx, mut sy, mut n) = (0.0f32, 0.0f32, 0usize);
    for y in size * 2 / 5..size {
        for x in 0..size {
            if is_red(px(frame, size, x, y)) {
                sx += x as f32;
                sy += y as f32;
                n += 1;
            }
        }
    }
    let min_px = (size * size / 800).max(3);
    let (car_x, car_y, car_seen) = if n >= min_px {
        (sx / n as f32, sy / n as f32, true)
    } else {
        // Car Racing's car sits at the centre column, 5/6 down the 84-row view.
        (size as f32 / 2.0, size as f32 * 0.83, false)
    };
    // The car's box: about 1/12 of the view wide, 1/10 high (the car's own pixels inside it
    // are left out).
    let hw = (size as f32 / 24.0).max(2.0);
    let hh = (size as f32 / 20.0).max(2.0);
    let clamp = |v: f32| (v.max(0.0) as usize).min(size - 1);
    let (x0, x1) = (clamp(car_x - hw), clamp(car_x + hw));
    let (y0, y1) = (clamp(car_y - hh), clamp(car_y + hh));
    let (mut green, mut other) = (0usize, 0usize);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let p = px(frame, size, x, y);
            if is_car(p) {
                continue;
            }
            if is_green(p) {
                green += 1;
            } else {
                other += 1;
            }
        }
    }
    let green_under = if green + other == 0 {
        0.0
    } else {
        green as f32 / (green + other) as f32
    };
    // The road ahead: rows a quarter to a tenth of the view above the car.
    let (r0, r1) = (
        clamp(car_y - size as f32 * 0.25),
        clamp(car_y - size as f32 * 0.1),
    );
    let (mut rx, mut rn) = (0.0f32, 0usize);
    for y in r0..=r1 {
        for x in 0..size {
            if is_road(px(frame, size, x, y)) {
                rx += x as f32;
                rn += 1;
            }
        }
    }
    View {
        car_x,
        car_y,
        car_seen,
        green_under,
        road_ahead_x: (rn > 0).then(|| rx / rn as f32),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(size: usize, road: std::ops::Range<usize>, car_x: usize) -> Vec<u8> {
        let mut f = vec![0u8; size * size * 3];
        for y in 0..size {
            for x in 0..size {
                let p = if road.contains(&x) {
                    [105, 105, 105]
                } else {
                    [102, 204, 102]
                };
                f[(y * size + x) * 3..][..3].copy_from_slice(&p);
            }
        }
        for y in 60..66 {
            for x in car_x - 2..=car_x + 2 {
                f[(y * size + x) * 3..][..3].copy_from_slice(&[204, 0, 0]);
            }
        }
        f
    }

    #[test]
    fn car_road_and_grass_are_found() {
        let on_road = look(&frame(84, 20..64, 40), 84);
        assert!(on_road.car_seen);
        assert!((on_road.car_x - 40.0).abs() < 0.5, "{on_road:?}");
        assert!(!on_road.is_unsafe(), "{on_road:?}");
        let road = on_road.road_ahead_x.expect("road ahead");
        assert!((road - 41.5).abs() < 1.0, "{road}");
        let on_grass = look(&frame(84, 20..64, 10), 84);
        assert!(on_grass.is_unsafe(), "{on_grass:?}");
        assert!(!look(&[], 84).is_unsafe());
    }

    #[test]
    fn a_blurred_car_is_the_car_and_a_dark_road_is_not() {
        assert!(is_car([204, 0, 0]));
        assert!(is_car([102, 49, 78]), "decoded car blur");
        assert!(!is_car([60, 60, 60]), "dark decoded road");
        assert!(!is_car([102, 204, 102]) && !is_car([105, 105, 105]));
    }
}
