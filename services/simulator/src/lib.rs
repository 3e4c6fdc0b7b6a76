//! dropj-simulator (being built).
