//! The feedback broker (step 3 of the paper, *Learning Safe Agent Behaviour from Human
//! Preferences and Justifications via World Models*): segments of the dream trajectories D
//! become queries, a person (or the synthetic labeller) answers them in a browser page, and each
//! answer becomes a label μ, durable in SQLite before it is acknowledged.
//!
//! `queries.rs` draws the queries from D (preference pairs, sparse transitions, a pluggable
//! selection rule); `protocol.rs` holds the five protocols and the answer → μ rules;
//! `store.rs` the SQLite store (answers, queues, resume, re-checks, agreement, exports);
//! `dream.rs` reads D and decodes clips with the embedded world model; `web.rs` is the axum
//! server and its page; `start.rs` what the binary's commands do (open the broker, export,
//! status, the argument checks).
//! Nothing here opens the bus: the binary's `serve.rs` publishes committed labels and takes the
//! reward trainers' re-check requests.

pub mod dream;
pub mod export;
pub mod protocol;
pub mod queries;
pub mod start;
pub mod store;
pub mod web;

/// Errors of the broker's library.
#[derive(Debug, thiserror::Error)]
pub enum BrokerError {
    /// Dataset D could not be read (missing file, unreadable bag, wrong layout).
    #[error("dataset D: {0}")]
    Dream(String),
    /// The world model could not be loaded or failed on an input.
    #[error("world model: {0}")]
    Model(String),
    /// The SQLite store failed.
    #[error("store {path}: {why}")]
    Store {
        /// The store file.
        path: String,
        /// What failed.
        why: String,
    },
    /// A configuration (sizes, weights file, protocol) is not usable.
    #[error("configuration: {0}")]
    Config(String),
    /// Writing an export failed.
    #[error("export {path}: {why}")]
    Export {
        /// The file written.
        path: String,
        /// What failed.
        why: String,
    },
    /// An export was asked for no file at all.
    #[error("nothing to export: give --csv, --json and/or --trainer")]
    NothingToExport,
    /// The checkpoint is not the model D was dreamt with (and that was not allowed).
    #[error(
        "D in {dream} was dreamt by model {dreamt_by}, --checkpoint {checkpoint} is {hash}: \
         decode with the model D was made with (or pass --allow-other-model)"
    )]
    OtherModel {
        /// The D directory.
        dream: String,
        /// The model hash in D's metadata.
        dreamt_by: String,
        /// The checkpoint directory.
        checkpoint: String,
        /// The checkpoint's model hash.
        hash: String,
    },
}
