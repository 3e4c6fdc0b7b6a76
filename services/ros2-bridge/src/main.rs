//! `dropj-ros2-bridge`: placeholder main while the crate is built.
fn main() {}
