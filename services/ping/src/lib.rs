//! Round-trip statistics for the `dropj-ping` diagnostics service: latency percentiles and loss
//! from a set of round trips. No bus code here; `main.rs` wires it to Zenoh.

use std::time::Duration;

/// Summary of a set of round trips.
#[derive(Debug, Clone, PartialEq)]
pub struct RttSummary {
    /// Round trips measured.
    pub n: usize,
    /// Median round trip.
    pub p50: Duration,
    /// 99th percentile.
    pub p99: Duration,
    /// Slowest.
    pub max: Duration,
}

/// Nearest-rank percentile `q` (0..=1) of sorted samples.
pub fn percentile(sorted: &[Duration], q: f64) -> Duration {
    if sorted.is_empty() {
        return Duration::ZERO;
    }
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[rank - 1]
}

/// Summarises round-trip times (order does not matter).
pub fn summarize(mut rtts: Vec<Duration>) -> RttSummary {
    rtts.sort_unstable();
    RttSummary {
        n: rtts.len(),
        p50: percentile(&rtts, 0.5),
        p99: percentile(&rtts, 0.99),
        max: rtts.last().copied().unwrap_or_default(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles() {
        let ms = |v: u64| Duration::from_millis(v);
        let s = summarize((1..=100).rev().map(ms).collect());
        assert_eq!((s.n, s.p50, s.p99, s.max), (100, ms(50), ms(99), ms(100)));
        assert_eq!(summarize(vec![]).p50, Duration::ZERO);
        assert_eq!(summarize(vec![ms(7)]).p99, ms(7));
    }
}
