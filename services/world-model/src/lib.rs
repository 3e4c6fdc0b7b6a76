//! dropj-world-model (being built).
