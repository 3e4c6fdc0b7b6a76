//! dropj-dataset (being built).
