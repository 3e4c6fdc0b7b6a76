//! dropj-bus (being built).
