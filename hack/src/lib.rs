//! `dropj-workspace-hack`, generated and kept by `cargo hakari` (`make hakari`): every member
//! depends on it, and it depends on each third-party crate with the union of the features the
//! whole workspace enables. So a per-package command (`cargo test -p dropj-simulator`,
//! `cargo run -p dropj-simulator --example …`) resolves the same features as `make test` and
//! reuses its build instead of compiling zenoh, rapier2d and their dependencies a second time.
//! No code lives here. `tests/tests/tidy.rs` checks that every member depends on it.
