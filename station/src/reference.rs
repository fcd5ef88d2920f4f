//! Leader references: the circle (at a rate or a speed, about any centre), the ranges of the
//! straight line and the waypoint path at a constant speed (the line and the figure eight are
//! closed forms in [`Reference::at`]).

use nalgebra::{Vector2, Vector4};
use vehicle_sim::bounds::{self, Range};

/// The leader's reference, checked.
#[derive(Debug, Clone, PartialEq)]
pub enum Reference {
    /// A circle of radius [m] at a rate [rad/s] about a centre.
    Circle(Circle),
    /// A fixed point [m].
    Hold(Vector2<f64>),
    /// A straight line from the origin at this velocity [m/s].
    Line(Vector2<f64>),
    /// A figure eight of half-width `size` [m] at `rate` [rad/s].
    FigureEight {
        /// A [m].
        size: f64,
        /// w [rad/s].
        rate: f64,
    },
    /// Waypoints at a constant speed.
    Waypoints(WaypointPath),
}

impl Reference {
    /// `[p*(t), v*(t)]`.
    pub fn at(&self, t: f64) -> Vector4<f64> {
        match *self {
            Reference::Circle(ref circle) => circle.at(t),
            Reference::Hold(p) => Vector4::new(p.x, p.y, 0.0, 0.0),
            Reference::Line(v) => Vector4::new(v.x * t, v.y * t, v.x, v.y),
            Reference::FigureEight { size, rate } => {
                let (s, c) = (rate * t).sin_cos();
                let (s2, c2) = (2.0 * rate * t).sin_cos();
                Vector4::new(size * s, 0.5 * size * s2, size * rate * c, size * rate * c2)
            }
            Reference::Waypoints(ref path) => path.at(t),
        }
    }
}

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
/// A circle's speed along it [m/s] (its sign is the direction, as the rate's).
pub const CIRCLE_SPEED: Range = Range {
    lo: -100.0,
    hi: 100.0,
    unit: "m/s",
};
/// Most points of a waypoint path.
pub const MAX_WAYPOINTS: usize = 10_000;

/// A circle of radius R about a centre c at the angular rate w:
/// `p*(t) = c + (R sin(w t), -R cos(w t))`. It starts at `c - (0, R)` heading along +x (along
/// -x when w < 0); the default centre `(0, R)` starts it at the origin, the paper's form
/// `(R sin(w t), R (1 - cos(w t)))`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Circle {
    /// R [m].
    pub radius: f64,
    /// w [rad/s].
    pub rate: f64,
    /// c [m].
    pub centre: Vector2<f64>,
}

impl Circle {
    /// The paper's form: about `(0, R)`, starting at the origin.
    pub fn from_origin(radius: f64, rate: f64) -> Self {
        Self {
            radius,
            rate,
            centre: Vector2::new(0.0, radius),
        }
    }

    /// Where it starts, `c - (0, R)`.
    pub fn start(&self) -> Vector2<f64> {
        self.centre - Vector2::new(0.0, self.radius)
    }

    /// Speed along it, R w [m/s] (negative when clockwise).
    pub fn speed(&self) -> f64 {
        self.radius * self.rate
    }

    /// `[p*(t), v*(t)]`.
    pub fn at(&self, t: f64) -> Vector4<f64> {
        let (s, c) = (self.rate * t).sin_cos();
        let (r, w) = (self.radius, self.rate);
        Vector4::new(
            self.centre.x + r * s,
            self.centre.y - r * c,
            r * w * c,
            r * w * s,
        )
    }
}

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
    fn circles_start_where_they_say_and_run_at_their_speed() {
        let paper = Circle::from_origin(1.0, 0.2);
        assert_eq!(paper.start(), Vector2::zeros());
        for t in [0.0f64, 1.3, 7.0, 40.0] {
            let (s, c) = (0.2 * t).sin_cos();
            let want = Vector4::new(s, 1.0 - c, 0.2 * c, 0.2 * s);
            assert!((paper.at(t) - want).norm() < 1e-12, "t = {t}");
        }
        let moved = Circle {
            radius: 1.5,
            rate: -0.2,
            centre: Vector2::new(3.0, -1.0),
        };
        assert_eq!(moved.start(), Vector2::new(3.0, -2.5));
        let h = 1e-6;
        for t in [0.0, 2.0, 9.5] {
            let p = moved.at(t);
            let on = (Vector2::new(p[0], p[1]) - moved.centre).norm();
            assert!((on - 1.5).abs() < 1e-12, "off the circle at t = {t}: {on}");
            let v = Vector2::new(p[2], p[3]);
            assert!((v.norm() - 0.3).abs() < 1e-12);
            let fd = (moved.at(t + h) - moved.at(t - h)) / (2.0 * h);
            assert!((fd[0] - p[2]).abs() < 1e-6 && (fd[1] - p[3]).abs() < 1e-6);
        }
        assert!((moved.speed() + 0.3).abs() < 1e-12);
    }

    /// The paper scenario with its circle replaced by `circle` (the inside of `{ ... }`).
    fn paper_with_circle(circle: &str) -> Result<crate::Scenario, String> {
        let paper = crate::config::PAPER_TOML;
        let old = r#"reference = { kind = "circle", radius = 1.0, rate = 0.2 }"#;
        assert!(paper.contains(old));
        let text = paper.replacen(old, &format!("reference = {{ {circle} }}"), 1);
        crate::Scenario::from_toml_str(&text, std::path::Path::new("c.toml"))
            .map_err(|e| e.to_string())
    }

    #[test]
    fn circle_config_takes_a_rate_or_a_speed_and_a_centre() {
        let by_speed = paper_with_circle(r#"kind = "circle", radius = 2.0, speed = 0.4"#).unwrap();
        assert_eq!(
            by_speed.reference,
            Reference::Circle(Circle::from_origin(2.0, 0.2))
        );
        let centred = paper_with_circle(
            r#"kind = "circle", radius = 1.5, speed = -0.3, centre = [1.0, 2.0]"#,
        )
        .unwrap();
        let Reference::Circle(c) = centred.reference else {
            panic!("{:?}", centred.reference)
        };
        assert!((c.rate + 0.2).abs() < 1e-15 && c.centre == Vector2::new(1.0, 2.0));
        assert_eq!(c.start(), Vector2::new(1.0, 0.5));
        for (circle, field, says) in [
            (
                r#"kind = "circle", radius = 1.0"#,
                "`leader.reference`",
                "exactly one of `rate`",
            ),
            (
                r#"kind = "circle", radius = 1.0, rate = 0.2, speed = 0.2"#,
                "`leader.reference`",
                "exactly one of `rate`",
            ),
            (
                r#"kind = "circle", radius = 1.0, speed = 1e3"#,
                "`leader.reference.speed`",
                "[-100, 100] m/s",
            ),
            (
                r#"kind = "circle", radius = 0.001, speed = 1.0"#,
                "`leader.reference.speed`",
                "speed / radius must be a number in [-100, 100] rad/s, got 1000",
            ),
            (
                r#"kind = "circle", radius = 1.0, rate = 0.2, centre = [0.0, 1e5]"#,
                "`leader.reference.centre[1]`",
                "[-1e4, 1e4] m",
            ),
            (
                r#"kind = "circle", radius = 1.0, rate = 0.2, centre = [0.0]"#,
                "c.toml",
                "exactly 2 numbers",
            ),
            (
                r#"kind = "circle", radius = 1.0, rate = 0.2, start = [0.0, 0.0]"#,
                "c.toml",
                "unknown field `start`",
            ),
        ] {
            let m = paper_with_circle(circle).expect_err(circle);
            assert!(m.contains(field) && m.contains(says), "{circle}: {m}");
        }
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
