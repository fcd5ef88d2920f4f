//! Separation between vehicles: the smallest distance between any two of them (leader
//! included), found from their positions by a sweep along one axis with the points still in
//! reach kept ordered along the other (O(n log n) whatever the shape: a line abreast, a
//! column, a ring), the pairs closer than a distance, and the record of a run's smallest one
//! ([`SeparationSummary`]).
//!
//! The ground station ([`crate::ground`]) measures it at every formation tick from the
//! positions it knows; the simulators (`gcs::world`, `gcs::fleetsim`) from their vehicles'
//! states. The thresholds that warn and hold ([`crate::schema::SafetyConfig`]) act on the
//! pairs found here.

use nalgebra::Vector2;
use serde::Serialize;
use std::collections::BTreeSet;

/// A key that orders f64 as `total_cmp` does, for the sweep's ordered set.
fn key(v: f64) -> i64 {
    let b = v.to_bits() as i64;
    b ^ ((((b >> 63) as u64) >> 1) as i64)
}

/// The points' order along the axis of the larger spread, and that axis (0 x, 1 y).
fn sweep_order(points: &[Vector2<f64>]) -> (Vec<usize>, usize) {
    let range = |c: usize| {
        let (lo, hi) = points
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p[c]), hi.max(p[c]))
            });
        hi - lo
    };
    let axis = if range(1) > range(0) { 1 } else { 0 };
    let mut order: Vec<usize> = (0..points.len())
        .filter(|&i| points[i].iter().all(|v| v.is_finite()))
        .collect();
    order.sort_by(|&a, &b| points[a][axis].total_cmp(&points[b][axis]).then(a.cmp(&b)));
    (order, axis)
}

/// The sweep: calls `visit(i, j, d)` for pairs of points closer than `reach()` (with `i < j`),
/// every such pair at least once; `reach` may shrink as pairs are visited. Points with a
/// non-finite coordinate are left out.
fn sweep(
    points: &[Vector2<f64>],
    mut reach: impl FnMut() -> f64,
    mut visit: impl FnMut(usize, usize, f64),
) {
    let (order, axis) = sweep_order(points);
    let other = 1 - axis;
    let mut active: BTreeSet<(i64, usize)> = BTreeSet::new();
    let mut tail = 0;
    for &i in &order {
        let p = points[i];
        let r = reach();
        while tail < order.len() && p[axis] - points[order[tail]][axis] >= r {
            let q = order[tail];
            active.remove(&(key(points[q][other]), q));
            tail += 1;
        }
        let lo = (key(p[other] - r), 0);
        let hi = (key(p[other] + r), usize::MAX);
        if lo <= hi {
            for &(_, j) in active.range(lo..=hi) {
                let d = (points[j] - p).norm();
                if d < reach() {
                    visit(i.min(j), i.max(j), d);
                }
            }
        }
        active.insert((key(p[other]), i));
    }
}

/// The closest pair of `points` as (i, j, distance) with i < j, ties to the lowest indices;
/// None with fewer than two finite points.
pub fn closest_pair(points: &[Vector2<f64>]) -> Option<(usize, usize, f64)> {
    let best = std::cell::Cell::new(None::<(usize, usize, f64)>);
    sweep(
        points,
        || best.get().map_or(f64::INFINITY, |b| b.2),
        |i, j, d| {
            if best
                .get()
                .is_none_or(|b| d < b.2 || (d == b.2 && (i, j) < (b.0, b.1)))
            {
                best.set(Some((i, j, d)));
            }
        },
    );
    // The reach shrinks to the best distance, so a tie at exactly that distance found later
    // is not visited: at equal distance the first visited wins, which the sweep order fixes.
    best.get()
}

/// Every pair of `points` closer than `r`, as (i, j, distance) with i < j, sorted by (i, j).
pub fn pairs_within(points: &[Vector2<f64>], r: f64) -> Vec<(usize, usize, f64)> {
    let mut out = Vec::new();
    sweep(points, || r, |i, j, d| out.push((i, j, d)));
    out.sort_by_key(|p| (p.0, p.1));
    out
}

/// A run's smallest separation: how small, when, and between which vehicles.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SeparationSummary {
    /// The smallest distance between any two vehicles seen [m]; NaN (null in JSON) when never
    /// measured (fewer than two positions known).
    pub min: f64,
    /// Scenario time it was seen [s] (NaN when never).
    pub t: f64,
    /// The two vehicles: 0 the leader, i follower i (1-based, the scenario's order).
    pub vehicles: [usize; 2],
    /// Their system ids, when the scenario gives them (none for a fleet beyond the id space).
    pub sysids: Option<[u8; 2]>,
    /// Samples measured.
    pub samples: u64,
}

impl Default for SeparationSummary {
    fn default() -> Self {
        Self {
            min: f64::NAN,
            t: f64::NAN,
            vehicles: [0, 0],
            sysids: None,
            samples: 0,
        }
    }
}

impl SeparationSummary {
    /// Takes one sample at `t`: vehicles `a` and `b` (0 the leader, i follower i) the closest
    /// pair, `d` apart, with system ids `sysids` when known.
    pub fn add(&mut self, t: f64, a: usize, b: usize, d: f64, sysids: Option<[u8; 2]>) {
        self.samples += 1;
        if self.min.is_nan() || d < self.min {
            *self = Self {
                min: d,
                t,
                vehicles: [a, b],
                sysids,
                samples: self.samples,
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn brute(points: &[Vector2<f64>]) -> Option<f64> {
        let mut best: Option<f64> = None;
        for i in 0..points.len() {
            for j in i + 1..points.len() {
                let d = (points[i] - points[j]).norm();
                if best.is_none_or(|b| d < b) {
                    best = Some(d);
                }
            }
        }
        best
    }

    #[test]
    fn a_line_abreast_and_a_column_are_swept_along_their_length() {
        let line: Vec<_> = (0..500)
            .map(|k| Vector2::new(3.0, k as f64 * 0.4))
            .chain([Vector2::new(3.05, 100.1)])
            .collect();
        let (i, j, d) = closest_pair(&line).unwrap();
        assert_eq!((i, j), (250, 500));
        assert!((d - (0.05f64.powi(2) + 0.1f64.powi(2)).sqrt()).abs() < 1e-12);
        let column: Vec<_> = (0..4).map(|k| Vector2::new(-(k as f64), 0.0)).collect();
        assert_eq!(closest_pair(&column).unwrap().2, 1.0);
        assert!(closest_pair(&column[..1]).is_none());
        let within = pairs_within(&column, 1.5);
        assert_eq!(
            within.iter().map(|p| (p.0, p.1)).collect::<Vec<_>>(),
            vec![(0, 1), (1, 2), (2, 3)]
        );
    }

    #[test]
    fn non_finite_positions_are_left_out_and_the_record_keeps_the_smallest() {
        let pts = [
            Vector2::new(0.0, 0.0),
            Vector2::new(f64::NAN, 0.0),
            Vector2::new(2.0, 0.0),
        ];
        assert_eq!(closest_pair(&pts), Some((0, 2, 2.0)));
        let mut s = SeparationSummary::default();
        s.add(1.0, 0, 1, 0.5, Some([1, 2]));
        s.add(2.0, 1, 2, 0.7, None);
        s.add(3.0, 2, 3, 0.3, None);
        s.add(4.0, 0, 3, 0.3, None);
        assert_eq!((s.min, s.t, s.vehicles, s.samples), (0.3, 3.0, [2, 3], 4));
        let json = serde_json::to_string(&SeparationSummary::default()).unwrap();
        assert!(json.contains("\"min\":null"), "{json}");
    }

    proptest! {
        #[test]
        fn the_sweep_finds_what_every_pair_finds(
            pts in proptest::collection::vec((-20.0f64..20.0, -20.0f64..20.0), 0..60),
            r in 0.0f64..10.0,
        ) {
            let points: Vec<_> = pts.iter().map(|(x, y)| Vector2::new(*x, *y)).collect();
            prop_assert_eq!(closest_pair(&points).map(|p| p.2), brute(&points));
            let mut want = Vec::new();
            for i in 0..points.len() {
                for j in i + 1..points.len() {
                    let d = (points[i] - points[j]).norm();
                    if d < r {
                        want.push((i, j, d));
                    }
                }
            }
            prop_assert_eq!(pairs_within(&points, r), want);
        }
    }
}
