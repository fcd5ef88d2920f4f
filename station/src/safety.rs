//! The ground station's live safety checks, run at every formation tick before the
//! setpoints go out: separation between vehicles against the scenario's `[safety]`
//! thresholds, and the scenario's `[fence]` ([`crate::fence`]) on the setpoints and on the
//! vehicles. Holds go through the one hold mechanism ([`GroundStation::hold`],
//! [`HoldCause::Separation`] and [`HoldCause::Fence`]).
//!
//! Separation (from the positions the ground station knows, [`crate::separation`]):
//! - below `safety.min_separation` a pair is warned about, once per episode; the episode
//!   ends when the pair is 10 % farther apart than that again (so a pair that hovers at the
//!   threshold is not warned about every tick);
//! - below `safety.hard_separation` both vehicles of the pair are held, unless the release
//!   rule below already lets them go (they are on their way apart). A held pair is
//!   released once it is farther apart than `min_separation` (an operator moved one), or once
//!   the targets the two would be sent now are farther apart than `min_separation` and
//!   going straight for them opens the gap between the two (their closing rate toward their
//!   targets is positive). Two vehicles that would have to pass each other stay held until
//!   the operator releases them ([`crate::ground::OperatorAction::Release`] releases the
//!   operator's own hold only: a separation hold is released by this rule). A pair released
//!   while still closer than the hard limit is held again only if it comes [`RECLOSE`]
//!   closer than it was at its release (within its episode).
//!
//! Fence:
//! - every setpoint's position is kept in the allowed region (inside the polygon, the margin
//!   from its edges): a target outside is clamped onto the nearest allowed point
//!   ([`crate::fence::Fence::clamp`]) with its velocity zeroed (ours coast along it, a PX4
//!   follower's lead runs ahead along it), counted, and logged once per episode; a PX4
//!   follower's target is checked after its lead too. A target with no allowed point near it
//!   is not sent (counted as withheld);
//! - a vehicle whose position is outside the polygon is held until it is in the allowed
//!   region again.

use crate::commander::HoldCause;
use crate::ground::{GroundStation, StationEvent};
use crate::separation::pairs_within;
use nalgebra::{Vector2, Vector4};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};

/// How much farther apart than the warning distance a pair must be for its episode to end.
pub const EPISODE_HYSTERESIS: f64 = 1.1;
/// How much closer than at its release a released pair must come to be held again [m].
pub const RECLOSE: f64 = 0.01;

/// `[safety]` as written.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SafetyConfig {
    /// Two vehicles closer than this are warned about [m], in (0, 1e3]. Not
    /// `fleet.min_separation`, which refuses a generated fleet's slots at load.
    pub min_separation: f64,
    /// Two vehicles closer than this are both held [m], in (0, min_separation) (default
    /// none: warnings only).
    #[serde(default)]
    pub hard_separation: Option<f64>,
}

/// The checked `[safety]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Safety {
    /// Warning distance [m].
    pub min_separation: f64,
    /// Hard limit [m], below which both vehicles are held.
    pub hard_separation: Option<f64>,
}

impl SafetyConfig {
    /// Checks the table; errors name the field and what is allowed.
    pub fn check(&self) -> Result<Safety, (String, String)> {
        let m = self.min_separation;
        if !(m > 0.0 && m <= 1e3) {
            return Err((
                "safety.min_separation".into(),
                format!("must be in (0, 1000] m, got {m}"),
            ));
        }
        if let Some(h) = self.hard_separation {
            if !(h > 0.0 && h < m) {
                return Err((
                    "safety.hard_separation".into(),
                    format!(
                        "must be in (0, {m}) m (more than 0, less than safety.min_separation), \
                         got {h}"
                    ),
                ));
            }
        }
        Ok(Safety {
            min_separation: m,
            hard_separation: self.hard_separation,
        })
    }
}

/// Two vehicles' system ids.
pub type IdPair = (u8, u8);

/// What the safety checks did in a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct SafetyCounts {
    /// Separation warnings (pair episodes below `safety.min_separation`).
    pub separation_warnings: u64,
    /// Pairs held for coming closer than `safety.hard_separation`.
    pub separation_holds: u64,
    /// Setpoints whose target was clamped onto the fence's allowed region.
    pub fence_clamps: u64,
    /// Setpoints not sent: no allowed point near their target.
    pub fence_withheld: u64,
    /// Vehicles held for being outside the fence's polygon.
    pub fence_holds: u64,
}

/// The separation and fence state between ticks.
#[derive(Debug, Clone, Default)]
pub(crate) struct SafetyWatch {
    /// Pairs (vehicle a, vehicle b; 0 the leader, i follower i) in a warning episode.
    warned: BTreeSet<(usize, usize)>,
    /// Pairs held for the hard limit.
    held: BTreeSet<(usize, usize)>,
    /// Pairs released while still closer than the hard limit (their targets lead them
    /// apart), with their distance then [m]: not held again unless they close in on that.
    released: BTreeMap<(usize, usize), f64>,
    /// Vehicles (system ids) whose last setpoint was clamped.
    clamped: BTreeSet<u8>,
    /// Vehicles (system ids) held outside the fence.
    outside: BTreeSet<u8>,
    pub(crate) counts: SafetyCounts,
}

impl GroundStation {
    /// The separation and fence checks at `now` (scenario time `t`), before the setpoints
    /// go out; the separation was measured this tick ([`Self::measure_separation`]).
    pub(crate) fn check_safety(&mut self, now: f64, t: f64) {
        self.check_separation(now, t);
        self.check_fence(now);
    }

    fn check_separation(&mut self, now: f64, t: f64) {
        let Some(s) = self.scenario.safety else {
            return;
        };
        let reach = s.min_separation * EPISODE_HYSTERESIS;
        let close = match self.separation.closest {
            Some((_, _, d)) if d < reach => pairs_within(&self.separation.points, reach),
            _ => Vec::new(),
        };
        let mut within = BTreeSet::new();
        for &(a, b, d) in &close {
            within.insert((a, b));
            if d < s.min_separation && self.safety.warned.insert((a, b)) {
                self.safety.counts.separation_warnings += 1;
                let (ia, ib) = (self.vehicle_id(a), self.vehicle_id(b));
                self.events
                    .push((now, StationEvent::SeparationWarning(ia, ib, d)));
            }
            let closing_again = self
                .safety
                .released
                .get(&(a, b))
                .is_none_or(|&at| d < at - RECLOSE);
            if s.hard_separation.is_some_and(|h| d < h)
                && closing_again
                && !self.safety.held.contains(&(a, b))
                && !self.pair_may_go(a, b, t, s.min_separation)
            {
                self.safety.held.insert((a, b));
                self.safety.released.remove(&(a, b));
                self.safety.counts.separation_holds += 1;
                let (ia, ib) = (self.vehicle_id(a), self.vehicle_id(b));
                self.events
                    .push((now, StationEvent::SeparationHold(ia, ib, d)));
                self.hold(now, ia, HoldCause::Separation);
                self.hold(now, ib, HoldCause::Separation);
            }
        }
        let over: Vec<_> = self
            .safety
            .warned
            .iter()
            .filter(|p| !within.contains(p))
            .copied()
            .collect();
        self.safety.released.retain(|p, _| within.contains(p));
        for (a, b) in over {
            self.safety.warned.remove(&(a, b));
            let (ia, ib) = (self.vehicle_id(a), self.vehicle_id(b));
            self.events
                .push((now, StationEvent::SeparationClear(ia, ib)));
        }
        let go: Vec<_> = self
            .safety
            .held
            .iter()
            .filter(|&&(a, b)| self.pair_may_go(a, b, t, s.min_separation))
            .copied()
            .collect();
        for (a, b) in go {
            self.safety.held.remove(&(a, b));
            let d = (self.separation.points[a] - self.separation.points[b]).norm();
            self.safety.released.insert((a, b), d);
            let (ia, ib) = (self.vehicle_id(a), self.vehicle_id(b));
            self.events
                .push((now, StationEvent::SeparationRelease(ia, ib)));
            for (k, id) in [(a, ia), (b, ib)] {
                if !self.safety.held.iter().any(|p| p.0 == k || p.1 == k) {
                    self.release(now, id, HoldCause::Separation);
                }
            }
        }
    }

    /// Whether the held pair `a`, `b` may go at scenario time `t` (the module docs' rule).
    fn pair_may_go(&self, a: usize, b: usize, t: f64, min: f64) -> bool {
        let (pa, pb) = (self.separation.points[a], self.separation.points[b]);
        if !(pa.iter().chain(pb.iter()).all(|v| v.is_finite())) {
            return false;
        }
        if (pa - pb).norm() > min {
            return true;
        }
        let (ga, gb) = (self.target_of(a, t, pa), self.target_of(b, t, pb));
        let opening = (pa - pb).dot(&((ga - pa) - (gb - pb)));
        (ga - gb).norm() > min && opening > 0.0
    }

    /// Where vehicle `k` (0 the leader, i follower i) would be sent at scenario time `t`;
    /// an external leader, which is not sent anywhere, stays at `here`.
    fn target_of(&self, k: usize, t: f64, here: Vector2<f64>) -> Vector2<f64> {
        let g: Vector4<f64> = match k {
            0 if self.external_leader => return here,
            0 => self.formation.leader_target(t.max(0.0)),
            i => self.formation.follower_target(i - 1, t),
        };
        Vector2::new(g[0], g[1])
    }

    /// Holds a vehicle outside the fence's polygon, and releases it once it is in the
    /// allowed region again.
    fn check_fence(&mut self, now: f64) {
        let Some(fence) = self.scenario.fence.clone() else {
            return;
        };
        for k in 0..self.separation.points.len() {
            let p = self.separation.points[k];
            if !p.iter().all(|v| v.is_finite()) {
                continue;
            }
            let id = self.vehicle_id(k);
            let p = [p[0], p[1]];
            if !fence.contains(p) && self.safety.outside.insert(id) {
                self.safety.counts.fence_holds += 1;
                self.events.push((now, StationEvent::FenceOutside(id, p)));
                self.hold(now, id, HoldCause::Fence);
            } else if fence.allows(p) && self.safety.outside.remove(&id) {
                self.events.push((now, StationEvent::FenceInside(id)));
                self.release(now, id, HoldCause::Fence);
            }
        }
    }

    /// `target` for vehicle `id` kept in the fence's allowed region (the module docs):
    /// unchanged without a fence or inside it, clamped with its velocity zeroed, or None when
    /// it is not to be sent. `lead` gives where a stock follower's encoding would move it
    /// (a PX4 follower's lead), checked too.
    pub(crate) fn fence_target(
        &mut self,
        now: f64,
        id: u8,
        target: Vector4<f64>,
        lead: impl Fn(Vector4<f64>) -> Vector4<f64>,
    ) -> Option<Vector4<f64>> {
        let Some(fence) = &self.scenario.fence else {
            return Some(target);
        };
        let led = lead(target);
        if fence.allows([target[0], target[1]]) && fence.allows([led[0], led[1]]) {
            if self.safety.clamped.remove(&id) {
                self.events.push((now, StationEvent::FenceClear(id)));
            }
            return Some(target);
        }
        let Some(c) = fence.clamp([target[0], target[1]]) else {
            self.safety.counts.fence_withheld += 1;
            return None;
        };
        self.safety.counts.fence_clamps += 1;
        if self.safety.clamped.insert(id) {
            self.events
                .push((now, StationEvent::FenceClamp(id, [target[0], target[1]], c)));
        }
        Some(Vector4::new(c[0], c[1], 0.0, 0.0))
    }

    /// What the safety checks did so far.
    pub fn safety_counts(&self) -> SafetyCounts {
        self.safety.counts
    }

    /// Pairs of vehicles (system ids) in a separation warning episode now, and those held
    /// for the hard limit.
    pub fn separation_pairs(&self) -> (Vec<IdPair>, Vec<IdPair>) {
        let ids = |set: &BTreeSet<(usize, usize)>| {
            set.iter()
                .map(|&(a, b)| (self.vehicle_id(a), self.vehicle_id(b)))
                .collect()
        };
        (ids(&self.safety.warned), ids(&self.safety.held))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thresholds_are_checked_by_name() {
        let c = |m: f64, h: Option<f64>| {
            SafetyConfig {
                min_separation: m,
                hard_separation: h,
            }
            .check()
        };
        assert!(c(0.5, Some(0.2)).is_ok());
        assert_eq!(c(0.0, None).unwrap_err().0, "safety.min_separation");
        assert_eq!(c(f64::NAN, None).unwrap_err().0, "safety.min_separation");
        let e = c(0.5, Some(0.5)).unwrap_err();
        assert_eq!(e.0, "safety.hard_separation");
        assert!(e.1.contains("less than safety.min_separation"), "{}", e.1);
        // In a file: the file and the field named; an unknown key refused.
        let file = |table: &str| {
            let text = crate::config::PAPER_TOML.to_string() + table;
            crate::config::Scenario::from_toml_str(&text, std::path::Path::new("s.toml"))
        };
        let s = file("[safety]\nmin_separation = 0.4\nhard_separation = 0.2\n").unwrap();
        assert_eq!(s.safety.unwrap().hard_separation, Some(0.2));
        let e = file("[safety]\nmin_separation = 0.4\nhard_separation = 0.6\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("s.toml") && e.contains("`safety.hard_separation`"),
            "{e}"
        );
        assert!(file("[safety]\nmin_separation = 0.4\nhard = 0.1\n").is_err());
    }
}
