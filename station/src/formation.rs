//! The formation schedule: each follower's offset L_i(t) from the leader (eq. 15-16), as a
//! function of time. Offsets either step at given times or blend smoothly over a transition,
//! in which case the velocity part dL/dt is non-zero and enters the follower's target.

use nalgebra::{Vector2, Vector4};

/// One change of offset: from `at` on, the offset is `offset`, reached over `transition`
/// seconds (0 = a step).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OffsetChange {
    /// Time the change starts [s].
    pub at: f64,
    /// The new offset (x, y) [m].
    pub offset: Vector2<f64>,
    /// Duration of the blend [s]; 0 for a step.
    pub transition: f64,
}

/// A follower's offsets over time. The first change holds from the start of time; changes are
/// ordered by time and do not overlap (checked when the config is validated).
#[derive(Debug, Clone, PartialEq)]
pub struct FormationSchedule {
    changes: Vec<OffsetChange>,
}

/// Quintic smoothstep: zero first and second derivative at both ends, so the target's velocity
/// and acceleration stay continuous through a transition.
fn smoothstep(u: f64) -> (f64, f64) {
    let u = u.clamp(0.0, 1.0);
    let u2 = u * u;
    let value = u2 * u * (10.0 - 15.0 * u + 6.0 * u2);
    let slope = 30.0 * u2 * (1.0 - 2.0 * u + u2);
    (value, slope)
}

impl FormationSchedule {
    /// A schedule from its changes; must not be empty and must be time-ordered.
    pub fn new(changes: Vec<OffsetChange>) -> Self {
        assert!(
            !changes.is_empty(),
            "a formation schedule needs at least one offset"
        );
        Self { changes }
    }

    /// A constant offset.
    pub fn constant(offset: Vector2<f64>) -> Self {
        Self::new(vec![OffsetChange {
            at: 0.0,
            offset,
            transition: 0.0,
        }])
    }

    /// The changes, in time order.
    pub fn changes(&self) -> &[OffsetChange] {
        &self.changes
    }

    /// `L_i(t) = [offset, d offset / dt]`.
    pub fn offset(&self, t: f64) -> Vector4<f64> {
        // The last change that has started; the first one also covers all earlier times.
        let idx = self.changes.iter().rposition(|c| c.at <= t).unwrap_or(0);
        let cur = &self.changes[idx];
        if idx == 0 || cur.transition <= 0.0 || t >= cur.at + cur.transition {
            return Vector4::new(cur.offset.x, cur.offset.y, 0.0, 0.0);
        }
        let prev = self.changes[idx - 1].offset;
        let (value, slope) = smoothstep((t - cur.at) / cur.transition);
        let delta = cur.offset - prev;
        let p = prev + delta * value;
        let v = delta * (slope / cur.transition);
        Vector4::new(p.x, p.y, v.x, v.y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_follower_1() -> FormationSchedule {
        FormationSchedule::new(vec![
            OffsetChange {
                at: 0.0,
                offset: Vector2::new(-0.5, 0.5),
                transition: 0.0,
            },
            OffsetChange {
                at: 15.0,
                offset: Vector2::new(0.0, 0.6),
                transition: 0.0,
            },
        ])
    }

    #[test]
    fn steps_switch_exactly_at_their_time() {
        let s = paper_follower_1();
        assert_eq!(s.offset(-1.0), Vector4::new(-0.5, 0.5, 0.0, 0.0));
        assert_eq!(s.offset(14.999), Vector4::new(-0.5, 0.5, 0.0, 0.0));
        assert_eq!(s.offset(15.0), Vector4::new(0.0, 0.6, 0.0, 0.0));
        assert_eq!(s.offset(100.0), Vector4::new(0.0, 0.6, 0.0, 0.0));
    }

    #[test]
    fn smooth_transition_is_continuous_and_its_velocity_is_the_derivative() {
        let s = FormationSchedule::new(vec![
            OffsetChange {
                at: 0.0,
                offset: Vector2::new(-0.5, 0.5),
                transition: 0.0,
            },
            OffsetChange {
                at: 10.0,
                offset: Vector2::new(0.5, -0.5),
                transition: 4.0,
            },
        ]);
        assert_eq!(s.offset(10.0), Vector4::new(-0.5, 0.5, 0.0, 0.0));
        assert_eq!(s.offset(14.0), Vector4::new(0.5, -0.5, 0.0, 0.0));
        let h = 1e-6;
        for t in [10.3, 11.0, 12.0, 13.7] {
            let (a, b) = (s.offset(t - h), s.offset(t + h));
            let fd = (b - a) / (2.0 * h);
            let mid = s.offset(t);
            assert!(
                (fd[0] - mid[2]).abs() < 1e-6 && (fd[1] - mid[3]).abs() < 1e-6,
                "t {t}"
            );
        }
    }
}
