//! Per-process message counters, with rate-limited logging of drops.

use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// Counters of one process's bus traffic.
#[derive(Debug)]
pub struct Stats {
    received: AtomicU64,
    malformed: AtomicU64,
    version_mismatch: AtomicU64,
    last_warn: Mutex<Option<Instant>>,
}

/// At most one drop warning per this interval (the counters keep every drop).
const WARN_EVERY: Duration = Duration::from_secs(1);

impl Default for Stats {
    fn default() -> Self {
        Self::new()
    }
}

impl Stats {
    /// Zeroed counters.
    pub fn new() -> Self {
        Stats {
            received: AtomicU64::new(0),
            malformed: AtomicU64::new(0),
            version_mismatch: AtomicU64::new(0),
            last_warn: Mutex::new(None),
        }
    }
    /// Valid messages handled.
    pub fn received(&self) -> u64 {
        self.received.load(Ordering::Relaxed)
    }
    /// Messages dropped because they did not decode or had no envelope.
    pub fn malformed(&self) -> u64 {
        self.malformed.load(Ordering::Relaxed)
    }
    /// Messages dropped because the sender speaks another protocol version.
    pub fn version_mismatch(&self) -> u64 {
        self.version_mismatch.load(Ordering::Relaxed)
    }
    /// Counts one valid message.
    pub fn count_received(&self) {
        self.received.fetch_add(1, Ordering::Relaxed);
    }
    /// Counts a malformed message; calls `warn(total)` at most once per second.
    pub fn count_malformed(&self, warn: impl FnOnce(u64)) {
        let n = self.malformed.fetch_add(1, Ordering::Relaxed) + 1;
        self.maybe_warn(|| warn(n));
    }
    /// Counts a message of another protocol version; rate-limited `warn(total)`.
    pub fn count_version_mismatch(&self, warn: impl FnOnce(u64)) {
        let n = self.version_mismatch.fetch_add(1, Ordering::Relaxed) + 1;
        self.maybe_warn(|| warn(n));
    }
    fn maybe_warn(&self, warn: impl FnOnce()) {
        let Ok(mut last) = self.last_warn.lock() else {
            return;
        };
        let now = Instant::now();
        if last.is_none_or(|t| now.duration_since(t) >= WARN_EVERY) {
            *last = Some(now);
            warn();
        }
    }
}
