//! dropj-recorder (being built).
