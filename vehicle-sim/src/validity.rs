//! When a setpoint is due on the vehicle's own clock. A setpoint carries its time of validity
//! on the ground station's clock (`time_of_validity_ms`, the instant it is meant to land); the
//! vehicle never sees that clock directly, so it estimates the offset between the two from the
//! setpoints themselves, as ArduPilot's `JitterCorrection` does for timestamps: for each one,
//! `arrival - validity` is the clock offset plus how late that frame came. The median over the
//! last [`WINDOW`] setpoints is the offset of a frame that came on time; neither a lost frame,
//! a late one nor an early one (a frame that skipped the queue) moves it.
//!
//! A setpoint then is due at `validity + offset`: one that arrives early waits until then, one
//! that arrives late is used at once, and one dated further ahead than `max_early` is refused
//! (`future`), so that no single frame from the far future can pin the vehicle: the setpoints
//! after it would otherwise all be older than it, and refused as stale. Only a run of
//! [`WINDOW`]` / 2` such frames in a row, as a ground station whose clock jumped ahead sends,
//! makes it take the clock anew.
//!
//! With signing, the ground station's clock is also known first hand: it announces it against
//! the wall clock (signed SYSTEM_TIME), and a vehicle whose wall clock is synchronised puts it
//! on its own clock ([`ValidityClock::trust`]). That offset is used whenever it agrees with the
//! estimate from arrivals within a tolerance (the clock skew the vehicle allows): an attacker
//! who resends genuine frames ahead of the delayed link moves the estimate from arrivals, but
//! not what the ground station signed, so its early copies wait until they are due. Wall clocks
//! further apart than the tolerance fall back on the estimate (counted, `mismatched`).

use std::collections::VecDeque;

/// Setpoints over which the clock offset is taken.
pub const WINDOW: usize = 51;

/// What to do with one setpoint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Due {
    /// Due at this local time [s] (at or before the arrival: use it now).
    At(f64),
    /// Dated further ahead than the link allows: refuse it.
    Future,
}

/// The ground station's clock as seen from the vehicle.
#[derive(Debug, Clone)]
pub struct ValidityClock {
    max_early: f64,
    /// `arrival - validity` of the last setpoints taken [s].
    offsets: VecDeque<f64>,
    /// Setpoints refused as future in a row.
    future_run: usize,
    /// The offset from the ground station's own signed word (see [`ValidityClock::trust`]).
    trusted: Option<f64>,
    /// How far the trusted offset and the estimate may differ for the trusted one to be used.
    tolerance: f64,
    /// Setpoints for which the two differed by more than that.
    mismatched: u64,
}

impl ValidityClock {
    /// A clock that refuses setpoints due more than `max_early` seconds after they arrive
    /// and uses a trusted offset while it is within `tolerance` of the estimate.
    pub fn new(max_early: f64, tolerance: f64) -> Self {
        Self {
            max_early,
            offsets: VecDeque::with_capacity(WINDOW),
            future_run: 0,
            trusted: None,
            tolerance,
            mismatched: 0,
        }
    }

    /// The offset (local time minus the ground station's) as the ground station itself
    /// stated it, authenticated: from then on it is used while the estimate agrees.
    pub fn trust(&mut self, offset: f64) {
        self.trusted = Some(offset);
    }

    /// Forgets what was learnt of the clock (a ground station that started again).
    pub fn forget(&mut self) {
        self.offsets.clear();
        self.trusted = None;
        self.future_run = 0;
    }

    /// Setpoints for which the trusted offset and the estimate disagreed, so the estimate was
    /// used.
    pub fn mismatched(&self) -> u64 {
        self.mismatched
    }

    /// The offset used for the next setpoint: the trusted one while it agrees with the
    /// estimate, else the estimate.
    fn in_use(&mut self) -> Option<f64> {
        let estimate = self.offset()?;
        match self.trusted {
            Some(t) if (t - estimate).abs() <= self.tolerance => Some(t),
            Some(_) => {
                self.mismatched += 1;
                Some(estimate)
            }
            None => Some(estimate),
        }
    }

    /// The estimated offset (local time minus the ground station's) of a frame that came on
    /// time [s], once any setpoint was seen.
    pub fn offset(&self) -> Option<f64> {
        if self.offsets.is_empty() {
            return None;
        }
        let mut v: Vec<f64> = self.offsets.iter().copied().collect();
        v.sort_by(f64::total_cmp);
        Some(v[v.len() / 2])
    }

    /// A setpoint valid at `validity_ms` (ground station's clock) arrived at local time
    /// `arrival` [s]: when is it due?
    pub fn due(&mut self, arrival: f64, validity_ms: u32) -> Due {
        let validity = f64::from(validity_ms) * 1e-3;
        let seen = arrival - validity;
        let due = match self.in_use() {
            // The first setpoint sets the clock.
            None => arrival,
            Some(offset) => {
                let due = validity + offset;
                if due - arrival > self.max_early {
                    // A clock that really jumped ahead (a restarted ground station) dates
                    // every frame so; a forged frame or a few do not. After half a window
                    // of them in a row, the clock is taken anew.
                    self.future_run += 1;
                    if self.future_run < WINDOW / 2 {
                        return Due::Future;
                    }
                    self.offsets.clear();
                    arrival
                } else {
                    due
                }
            }
        };
        self.future_run = 0;
        if self.offsets.len() == WINDOW {
            self.offsets.pop_front();
        }
        self.offsets.push_back(seen);
        Due::At(due)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Setpoints sent every 20 ms on a clock 100 s behind the vehicle's, landing after `lag`.
    fn steady(clock: &mut ValidityClock, n: u32, lag: f64) {
        for k in 0..n {
            let validity_ms = 1000 + 20 * k;
            let arrival = 100.0 + f64::from(validity_ms) * 1e-3 + lag;
            assert!(matches!(clock.due(arrival, validity_ms), Due::At(_)));
        }
    }

    #[test]
    fn an_early_frame_waits_until_due_a_late_one_is_used_at_once() {
        let mut c = ValidityClock::new(2.0, 1.0);
        steady(&mut c, 60, 0.0);
        assert!((c.offset().unwrap() - 100.0).abs() < 1e-9);
        // Valid at 3.0 s on the ground station's clock, arriving 0.4 s early.
        match c.due(102.6, 3000) {
            Due::At(t) => assert!((t - 103.0).abs() < 1e-9, "{t}"),
            d => panic!("{d:?}"),
        }
        // Arriving 0.1 s late: due when it arrives.
        match c.due(103.2, 3100) {
            Due::At(t) => assert!((t - 103.1).abs() < 1e-9 && t <= 103.2, "{t}"),
            d => panic!("{d:?}"),
        }
    }

    #[test]
    fn a_frame_from_the_far_future_is_refused_and_moves_nothing() {
        let mut c = ValidityClock::new(2.0, 1.0);
        steady(&mut c, 60, 0.05);
        let before = c.offset();
        assert_eq!(c.due(102.0, 4_000_000_000), Due::Future);
        assert_eq!(c.offset(), before);
    }

    #[test]
    fn a_clock_that_jumps_ahead_is_taken_anew_after_half_a_window() {
        let mut c = ValidityClock::new(2.0, 1.0);
        steady(&mut c, 60, 0.0);
        let mut refused = 0;
        for k in 0..40u32 {
            let validity_ms = 3_600_000 + 20 * k;
            let arrival = 102.2 + f64::from(k) * 0.02;
            if c.due(arrival, validity_ms) == Due::Future {
                refused += 1;
            }
        }
        assert_eq!(refused, WINDOW / 2 - 1);
        assert!((c.offset().unwrap() - (102.2 - 3600.0)).abs() < 0.5);
    }

    #[test]
    fn a_trusted_offset_keeps_early_copies_waiting_when_the_estimate_moves() {
        let mut c = ValidityClock::new(2.0, 1.0);
        c.trust(50.0);
        // Every frame 0.4 s early: the estimate follows them, the trusted offset does not.
        let mut last = None;
        for k in 0..200u32 {
            let validity_ms = 20 * k;
            last = Some(c.due(50.0 + f64::from(validity_ms) * 1e-3 - 0.4, validity_ms));
        }
        assert!((c.offset().unwrap() - 49.6).abs() < 1e-9);
        match last {
            Some(Due::At(t)) => assert!((t - 53.98).abs() < 1e-9, "{t}"),
            d => panic!("{d:?}"),
        }
        assert_eq!(c.mismatched(), 0);
        // A wall clock 5 s off is no reason to hold every frame: the estimate takes over.
        let mut c = ValidityClock::new(2.0, 1.0);
        c.trust(55.0);
        steady(&mut c, 10, 0.0);
        match c.due(103.0, 3000) {
            Due::At(t) => assert!((t - 103.0).abs() < 1e-9, "{t}"),
            d => panic!("{d:?}"),
        }
        assert!(c.mismatched() > 0);
    }

    #[test]
    fn a_minority_of_early_frames_does_not_move_the_offset() {
        let mut c = ValidityClock::new(2.0, 1.0);
        for k in 0..200u32 {
            let validity_ms = 20 * k;
            let early = if k % 10 == 0 { 0.4 } else { 0.0 };
            let _ = c.due(50.0 + f64::from(validity_ms) * 1e-3 - early, validity_ms);
        }
        assert!((c.offset().unwrap() - 50.0).abs() < 1e-9);
    }
}
