//! dropj-tests (being built).
