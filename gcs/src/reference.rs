//! Leader references beyond the circle: the ranges of the straight line and the waypoint
//! path at a constant speed (the line and the figure eight are closed forms in
//! [`crate::config::Reference::at`]).

use nalgebra::{Vector2, Vector4};
use vehicle_sim::bounds::{self, Range};

/// A line's or a path's speed [m/s].
pub const LINE_SPEED: Range = Range {
    lo: 0.0,
    hi: 100.0,
    unit: "m/s",
};
/// A line's heading [rad].
pub const HEADING: Range = Range {
    lo: -1e4,
    hi: 1e4,
    unit: "rad",
};
/// Most points of a waypoint path.
pub const MAX_WAYPOINTS: usize = 10_000;

/// Straight segments between waypoints, run at a constant speed from the first point.
#[derive(Debug, Clone, PartialEq)]
pub struct WaypointPath {
    points: Vec<Vector2<f64>>,
    /// Path length at each point, from the first (closing segment included when looping).
    at_point: Vec<f64>,
    speed: f64,
    repeat: bool,
}

impl WaypointPath {
    /// A checked path; errors are (field under `leader.reference`, message).
    pub fn new(points: &[[f64; 2]], speed: f64, repeat: bool) -> Result<Self, (String, String)> {
        if !(2..=MAX_WAYPOINTS).contains(&points.len()) {
            return Err((
                "points".into(),
                format!(
                    "needs 2 to {MAX_WAYPOINTS} points [x, y], got {}",
                    points.len()
                ),
            ));
        }
        for (i, p) in points.iter().enumerate() {
            for (c, v) in p.iter().enumerate() {
                bounds::POSITION
                    .check(*v)
                    .map_err(|m| (format!("points[{i}][{c}]"), m))?;
            }
        }
        if !(speed > 0.0 && speed <= LINE_SPEED.hi) {
            return Err((
                "speed".into(),
                format!("must be in (0, {}] m/s, got {speed}", LINE_SPEED.hi),
            ));
        }
        let mut pts: Vec<Vector2<f64>> = points.iter().map(|p| Vector2::new(p[0], p[1])).collect();
        if repeat {
            pts.push(pts[0]);
        }
        let mut at_point = vec![0.0];
        for w in pts.windows(2) {
            let last = *at_point.last().expect("not empty");
            at_point.push(last + (w[1] - w[0]).norm());
        }
        if *at_point.last().expect("not empty") <= 0.0 {
            return Err((
                "points".into(),
                "all points are the same: the path has no length".into(),
            ));
        }
        Ok(Self {
            points: pts,
            at_point,
            speed,
            repeat,
        })
    }

    /// The path's length [m] (one lap when looping).
    pub fn length(&self) -> f64 {
        *self.at_point.last().expect("not empty")
    }

    /// `[p*(t), v*(t)]`: at the first point before t = 0, at the last one (at rest) once
    /// reached unless looping.
    pub fn at(&self, t: f64) -> Vector4<f64> {
        let total = self.length();
        let mut s = self.speed * t.max(0.0);
        if self.repeat {
            s = s.rem_euclid(total);
        } else if s >= total {
            let p = *self.points.last().expect("not empty");
            return Vector4::new(p.x, p.y, 0.0, 0.0);
        }
        // The segment [at_point[i], at_point[i + 1]) holding s, skipping zero-length ones.
        let i = (self.at_point.partition_point(|&a| a <= s) - 1).min(self.points.len() - 2);
        let (a, b) = (self.points[i], self.points[i + 1]);
        let len = self.at_point[i + 1] - self.at_point[i];
        let dir = (b - a) / len;
        let p = a + dir * (s - self.at_point[i]);
        let v = dir * self.speed;
        Vector4::new(p.x, p.y, v.x, v.y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Reference;

    #[test]
    fn waypoints_run_at_their_speed_and_hold_or_loop() {
        let pts = [[0.0, 0.0], [2.0, 0.0], [2.0, 1.0]];
        let path = WaypointPath::new(&pts, 0.5, false).unwrap();
        assert_eq!(path.at(1.0), Vector4::new(0.5, 0.0, 0.5, 0.0));
        assert_eq!(path.at(5.0), Vector4::new(2.0, 0.5, 0.0, 0.5));
        assert_eq!(path.at(100.0), Vector4::new(2.0, 1.0, 0.0, 0.0));
        let lap = WaypointPath::new(&pts, 0.5, true).unwrap();
        let total = 3.0 + 5f64.sqrt();
        assert!((lap.length() - total).abs() < 1e-12);
        let again = lap.at(total / 0.5 + 1.0);
        assert!(
            (again - Vector4::new(0.5, 0.0, 0.5, 0.0)).norm() < 1e-9,
            "{again}"
        );
    }

    #[test]
    fn bad_paths_are_refused() {
        assert_eq!(
            WaypointPath::new(&[[0.0, 0.0]], 1.0, false).unwrap_err().0,
            "points"
        );
        assert_eq!(
            WaypointPath::new(&[[0.0, 0.0], [1.0, 0.0]], 0.0, false)
                .unwrap_err()
                .0,
            "speed"
        );
        assert_eq!(
            WaypointPath::new(&[[0.0, 0.0], [f64::NAN, 0.0]], 1.0, false)
                .unwrap_err()
                .0,
            "points[1][0]"
        );
        assert_eq!(
            WaypointPath::new(&[[1.0, 1.0], [1.0, 1.0]], 1.0, false)
                .unwrap_err()
                .0,
            "points"
        );
    }

    #[test]
    fn line_and_figure_eight_velocities_are_the_derivatives() {
        let refs = [
            Reference::Line(Vector2::new(0.3, -0.1)),
            Reference::FigureEight {
                size: 2.0,
                rate: 0.3,
            },
        ];
        let h = 1e-6;
        for r in refs {
            assert_eq!(
                r.at(0.0).fixed_rows::<2>(0).norm(),
                0.0,
                "{r:?} starts at 0"
            );
            for t in [0.5, 3.0, 11.0] {
                let fd = (r.at(t + h) - r.at(t - h)) / (2.0 * h);
                let v = r.at(t);
                assert!((fd[0] - v[2]).abs() < 1e-6 && (fd[1] - v[3]).abs() < 1e-6);
            }
        }
    }
}
