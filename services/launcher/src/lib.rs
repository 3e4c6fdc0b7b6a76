//! dropj-launcher (being built).
