//! dropj-ping (being built).
