//! The broker bench (being written).
fn main() {}
