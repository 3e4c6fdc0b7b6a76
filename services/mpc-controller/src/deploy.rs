//! The real-time deployment's timing rules, bus-free: the [`Watchdog`] that decides, from the
//! arrival times of observations and the time a plan took, when the safe action (no gas, brake)
//! must be published instead of the controller's, and counts each case. `serve.rs` calls it
//! from the 50 Hz loop and the controller thread; the rules are tested here with made-up clocks.

use std::time::{Duration, Instant};

/// Counters of the deployment (printed at the end and in the status log).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DeployCounters {
    /// Observations acted on.
    pub acted: u64,
    /// Safe actions published because no fresh observation arrived within two periods.
    pub stale_safe: u64,
    /// Safe actions published because a plan finished past its deadline.
    pub deadline_safe: u64,
    /// Safe actions published because the policy refused the observation (bad frame, NaN).
    pub policy_safe: u64,
    /// Times the controller started over (first observation, after a gap, a new episode).
    pub resets: u64,
}

/// What to do with an observation that just arrived.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OnObs {
    /// Go on with the controller's state.
    Continue,
    /// Start the controller over first: the first observation, one after a gap of more than
    /// two periods (the simulator restarted), or a new episode.
    Reset,
}

/// The watchdog of one controller: period `period` (20 ms at 50 Hz).
#[derive(Debug, Clone)]
pub struct Watchdog {
    period: Duration,
    last_obs: Option<Instant>,
    last_safe: Option<Instant>,
    new_episode: bool,
    reset_pending: bool,
    /// The counters.
    pub counters: DeployCounters,
}

impl Watchdog {
    /// A watchdog for control period `period`.
    pub fn new(period: Duration) -> Watchdog {
        Watchdog {
            period,
            last_obs: None,
            last_safe: None,
            new_episode: false,
            reset_pending: false,
            counters: DeployCounters::default(),
        }
    }

    /// The control period.
    pub fn period(&self) -> Duration {
        self.period
    }

    /// The simulator announced a new episode: the next observation resets the controller.
    pub fn episode_started(&mut self) {
        self.new_episode = true;
    }

    /// An observation arrived at `now` (called where observations are received, so a busy
    /// controller does not make them look stale). The first one, and one after a gap of more
    /// than two periods, make the controller start over when it takes the next.
    pub fn arrived(&mut self, now: Instant) {
        let gap = self
            .last_obs
            .is_none_or(|t| now.saturating_duration_since(t) > 2 * self.period);
        self.last_obs = Some(now);
        self.reset_pending |= gap;
    }

    /// The controller takes the latest observation: start over or go on.
    pub fn take(&mut self) -> OnObs {
        let reset = std::mem::take(&mut self.reset_pending) | std::mem::take(&mut self.new_episode);
        if reset {
            self.counters.resets += 1;
            OnObs::Reset
        } else {
            OnObs::Continue
        }
    }

    /// [`Watchdog::arrived`] and [`Watchdog::take`] at once (an observation acted on as it
    /// arrives).
    pub fn on_obs(&mut self, now: Instant) -> OnObs {
        self.arrived(now);
        self.take()
    }

    /// True when no fresh observation arrived within two periods of `now` (or none ever).
    pub fn stale(&self, now: Instant) -> bool {
        self.last_obs
            .is_none_or(|t| now.saturating_duration_since(t) > 2 * self.period)
    }

    /// Called by the loop's frequent check: true when a safe action must be published now (the
    /// observations are stale and no safe action went out in the last period). Counts it.
    pub fn tick(&mut self, now: Instant) -> bool {
        if !self.stale(now) || self.last_obs.is_none() {
            return false;
        }
        let due = self
            .last_safe
            .is_none_or(|t| now.saturating_duration_since(t) >= self.period);
        if due {
            self.last_safe = Some(now);
            self.counters.stale_safe += 1;
        }
        due
    }

    /// A plan for the observation that arrived at `arrived` finished at `done`: true when it is
    /// in time (within one period), otherwise counts a deadline miss (publish the safe action).
    pub fn plan_done(&mut self, arrived: Instant, done: Instant) -> bool {
        if done.saturating_duration_since(arrived) > self.period {
            self.counters.deadline_safe += 1;
            false
        } else {
            self.counters.acted += 1;
            true
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: Duration = Duration::from_millis(20);

    #[test]
    fn fresh_observations_keep_the_controller_and_a_gap_resets_it() {
        let t0 = Instant::now();
        let mut w = Watchdog::new(P);
        assert!(!w.tick(t0), "nothing before the first observation");
        assert_eq!(
            w.on_obs(t0),
            OnObs::Reset,
            "the first observation starts over"
        );
        for k in 1..10u32 {
            let t = t0 + P * k;
            assert_eq!(w.on_obs(t), OnObs::Continue);
            assert!(!w.tick(t + P / 2));
        }
        let last = t0 + P * 9;
        assert!(!w.tick(last + 2 * P), "exactly two periods is still fresh");
        assert!(w.tick(last + 2 * P + Duration::from_millis(1)), "brake");
        assert!(
            !w.tick(last + 2 * P + Duration::from_millis(5)),
            "once a period"
        );
        assert!(w.tick(last + 3 * P + Duration::from_millis(2)), "and again");
        assert_eq!(w.counters.stale_safe, 2);
        assert_eq!(
            w.on_obs(last + 10 * P),
            OnObs::Reset,
            "resumes after the gap"
        );
        assert!(!w.tick(last + 10 * P + P / 2));
        w.episode_started();
        assert_eq!(w.on_obs(last + 11 * P), OnObs::Reset);
        assert_eq!(w.on_obs(last + 12 * P), OnObs::Continue);
        assert_eq!(w.counters.resets, 3);
    }

    #[test]
    fn observations_arriving_while_the_controller_is_busy_are_fresh() {
        let t0 = Instant::now();
        let mut w = Watchdog::new(P);
        w.arrived(t0);
        assert_eq!(w.take(), OnObs::Reset);
        // Observations keep arriving every period; the controller takes one every 3 periods.
        for k in 1..12u32 {
            w.arrived(t0 + P * k);
            assert!(!w.tick(t0 + P * k + P / 2), "fresh at {k}");
            if k % 3 == 0 {
                assert_eq!(w.take(), OnObs::Continue, "no gap in the arrivals");
            }
        }
        assert_eq!(w.counters.stale_safe, 0);
    }

    #[test]
    fn a_late_plan_is_counted_and_refused() {
        let t0 = Instant::now();
        let mut w = Watchdog::new(P);
        assert!(w.plan_done(t0, t0 + P));
        assert!(!w.plan_done(t0, t0 + P + Duration::from_millis(1)));
        assert_eq!((w.counters.acted, w.counters.deadline_safe), (1, 1));
    }
}
