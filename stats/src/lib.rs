//! The paper's significance tests (Mann-Whitney U, Kruskal-Wallis, Dunn with Holm), rank
//! correlation, and the comparison tables and box plots of an evaluation. Every p-value follows
//! the rule of scipy 1.17 (and scikit-posthocs 0.19 for Dunn) exactly; stats/README.md states the
//! rule of each test and `stats/tests/scipy_golden.rs` checks them against scipy's values.
//! Pure: no bus, and no files except the report outputs a caller asks [`report::Report::write`]
//! for.

mod csv_read;
mod describe;
mod error;
mod kruskal;
mod mann_whitney;
pub mod plot;
mod rank;
pub mod report;
mod spearman;

pub use describe::{Describe, describe, quantile};
pub use error::StatsError;
pub use kruskal::{Dunn, Kruskal, dunn, holm, kruskal};
pub use mann_whitney::{Alternative, MannWhitney, MwuMethod, mann_whitney_u, mann_whitney_u_with};
pub use rank::{Ranks, rankdata};
pub use spearman::{Spearman, spearman};
