//! What a player or a labeller can see in a decoded frame of Car Racing (84×84 after the
//! paper's preprocessing) or Obstacle Car Racing (128×128), and nothing else: a dream, or a
//! clip shown to a labeller, has no simulator state.
//!
//! `look.rs` is dream play's view (the car found by its red pixels, green under it, the road
//! ahead); `scene.rs` is the labeller's (every surface of the palettes classified by colour
//! with margins for the VAE's blur, what lies in the car's footprint at its fixed place in the
//! car-following view, and how far the ground moved between two frames); `sight.rs` is what
//! makes a frame unsafe to such a reader. Pure: no I/O.

pub mod look;
pub mod scene;
pub mod sight;

pub use look::{View, is_car, is_green, is_red, is_road, look};
pub use scene::{
    EnvKind, Footprint, Surface, Under, classify, footprint, grass_cover, greenness, ground_shift,
    side_strips, under_car,
};
