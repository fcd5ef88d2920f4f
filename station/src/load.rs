//! The ground station's own load: ticks run and late, the lateness histogram, the receive
//! backlog ([`LoopLoad`]).

use serde::Serialize;

/// How well the ground station keeps up: how late its formation ticks ran against their
/// schedule, and the largest batch of frames that waited to be taken in.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct LoopLoad {
    /// Ticks run.
    pub ticks: u64,
    /// Ticks that ran more than two setpoint periods late.
    pub late_ticks: u64,
    /// The largest lateness of a tick [s].
    pub max_lateness: f64,
    /// The most received frames that waited at once (the shell's receive backlog).
    pub max_backlog: u64,
    /// The median lateness of a tick [s], to [`LATENESS_BUCKET`] (the upper edge of its
    /// bucket; beyond [`LatenessHistogram`]'s range, the largest lateness).
    pub lateness_p50: f64,
    /// The 99th percentile of a tick's lateness [s], likewise.
    pub lateness_p99: f64,
    #[serde(skip)]
    pub(crate) histogram: LatenessHistogram,
}

/// Width of a bucket of [`LatenessHistogram`] [s].
pub const LATENESS_BUCKET: f64 = 0.5e-3;

/// How many ticks ran how late: [`LATENESS_BUCKET`]-wide buckets from 0 to 250 ms, then one for
/// everything later. Fixed size, so it costs the loop the same at any run length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct LatenessHistogram {
    pub(crate) counts: [u32; 501],
}

impl Default for LatenessHistogram {
    fn default() -> Self {
        Self { counts: [0; 501] }
    }
}

impl LatenessHistogram {
    pub(crate) fn add(&mut self, lateness: f64) {
        let last = self.counts.len() - 1;
        // Not late (or a clock that stepped back) counts as 0; NaN lands in bucket 0 too.
        let i = ((lateness.max(0.0) / LATENESS_BUCKET).ceil() as usize).min(last);
        self.counts[i] = self.counts[i].saturating_add(1);
    }

    /// The `q` quantile as its bucket's upper edge, or `beyond` if it falls past the range.
    pub(crate) fn quantile(&self, q: f64, beyond: f64) -> f64 {
        let total: u64 = self.counts.iter().map(|&c| u64::from(c)).sum();
        let rank = (q * total as f64).ceil().max(1.0) as u64;
        let mut seen = 0;
        for (i, &c) in self.counts.iter().enumerate() {
            seen += u64::from(c);
            if seen >= rank {
                return if i == self.counts.len() - 1 {
                    beyond
                } else {
                    i as f64 * LATENESS_BUCKET
                };
            }
        }
        0.0
    }
}

impl LoopLoad {
    pub(crate) fn tick(&mut self, lateness: f64, period: f64) {
        self.ticks += 1;
        if lateness > 2.0 * period {
            self.late_ticks += 1;
        }
        self.max_lateness = self.max_lateness.max(lateness);
        self.histogram.add(lateness);
        self.lateness_p50 = self.histogram.quantile(0.5, self.max_lateness);
        self.lateness_p99 = self.histogram.quantile(0.99, self.max_lateness);
    }

    /// True when the run was degraded by overload: more than 5 % of the ticks ran more than
    /// two setpoint periods late.
    pub fn degraded(&self) -> bool {
        self.late_ticks * 20 > self.ticks
    }
}
