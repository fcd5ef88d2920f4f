//! Generated fleets: a scenario's `[fleet]` table gives a follower count, a spacing and a
//! schedule of shapes (line, column, wedge, ring, grid) instead of listing every follower by
//! hand; this module turns it into each follower's formation schedule, initial state and
//! disturbance, and refuses slots that overlap.
//!
//! Offsets are in the scenario's frame, as hand-written ones are (x ahead of the leader's
//! initial heading, y to its left), relative to the leader's hand point. Follower j
//! (1-based) takes slot j of the first shape; at each change of shape every follower is
//! given the slot of the new shape that makes the total squared distance from the old slots
//! least (`assignment = "min-distance"`, the default: [`crate::assignment`], so that paths
//! do not cross), or slot j again (`assignment = "slot-order"`). A change of shape is a
//! change of every follower's offset at the same time (a step, or a blend over
//! `transition`).
//!
//! | shape | slot j (s = spacing, k = ceil(j / 2), side = + for odd j, - for even j) |
//! |---|---|
//! | `line` | abreast of the leader: (0, side k s) |
//! | `column` | in file behind it: (-j s, 0) |
//! | `wedge` | a V behind it: (-k depth, side k s), depth defaults to s |
//! | `ring` | a circle about it, slot 1 straight behind, counter-clockwise: radius R at angle pi + 2 pi (j - 1) / n; R defaults to s / (2 sin(pi / n)), so neighbours are s apart |
//! | `grid` | rows behind it, `columns` wide (default ceil(sqrt(n))), centred: (-(row + 1) s, (col - (columns - 1) / 2) s) |
//!
//! The paper's switch is a wedge with spacing 0.5 followed at 15 s by a line with spacing 0.6
//! (for two followers these give exactly the paper's offsets).
//!
//! Checks: every shape's slots are at least `min_separation` apart from each other and from
//! the leader (the slot (0, 0)); the first one closer names both slots and their distance.
//! Slots are checked at each shape, not along a blend between two shapes.
//!
//! Followers start at their first slot (plus `start_offset`), heading as the leader starts,
//! at rest. Their disturbance is `disturbance` when given, otherwise the paper scenario's
//! follower disturbances cycled: follower j gets the paper's `index = 1 + (j - 1) mod 2`
//! (odd followers that of the paper's follower 1, even ones that of its follower 2).

use crate::formation::{FormationSchedule, OffsetChange};
use crate::schema::{DisturbanceConfig, TIME};
use nalgebra::Vector2;
use serde::Deserialize;
use vehicle_sim::bounds::{self, exact, Range};

/// Most followers a generated fleet may have.
pub const MAX_FLEET: usize = 10_000;
/// The most work the least-distance assignment may take at load: count^3 summed over the
/// changes of shape (2e9, about 2 s on one core: a change of 1000 followers from a wedge to
/// a line takes 1.07 s, `cargo bench -p gcs --bench fleet -- assignment`).
pub const ASSIGNMENT_BUDGET: f64 = 2e9;
/// Most shapes in a fleet's schedule.
pub const MAX_SHAPES: usize = 1_000;
/// A fleet's spacing, depth and ring radius [m].
pub const SPACING: Range = Range {
    lo: 1e-3,
    hi: 1e3,
    unit: "m",
};
/// A fleet's minimum separation [m].
pub const SEPARATION: Range = Range {
    lo: 0.0,
    hi: 1e3,
    unit: "m",
};

fn default_spacing() -> f64 {
    0.5
}
fn default_separation() -> f64 {
    0.2
}

/// The `[fleet]` table: a generated set of followers.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FleetConfig {
    /// Number of followers, 1..=10 000 (on the wire, `gcs up`, `gcs run` and
    /// `gcs simulate --network`, at most 253: one MAVLink system id each).
    pub count: usize,
    /// Distance between neighbouring slots [m] (default 0.5), in [1e-3, 1e3]; a shape may
    /// set its own.
    #[serde(default = "default_spacing")]
    pub spacing: f64,
    /// Slots closer than this to each other or to the leader are refused [m] (default 0.2),
    /// in [0, 1e3].
    #[serde(default = "default_separation")]
    pub min_separation: f64,
    /// Where each follower starts relative to its first slot [m] (default [0, 0]), each
    /// coordinate in [-1e4, 1e4].
    #[serde(default, deserialize_with = "exact")]
    pub start_offset: [f64; 2],
    /// Every follower's disturbance (default: the paper's follower disturbances cycled, see
    /// the module docs).
    #[serde(default)]
    pub disturbance: Option<DisturbanceConfig>,
    /// Which follower takes which slot at a change of shape: `min-distance` or `slot-order`
    /// (default `min-distance` while its cost, count^3 per change of shape, stays within
    /// [`ASSIGNMENT_BUDGET`]; `slot-order` beyond).
    #[serde(default)]
    pub assignment: Option<Assignment>,
    /// The shapes over time (1 to 1000 entries); the first must be at 0.
    pub shapes: Vec<ShapeConfig>,
}

/// How followers are given the slots of a new shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Assignment {
    /// The least total squared distance from the old slots ([`crate::assignment`]).
    #[default]
    MinDistance,
    /// Follower j takes slot j of every shape.
    SlotOrder,
}

/// A shape's kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ShapeKind {
    /// Abreast of the leader, alternating left and right.
    Line,
    /// In file behind the leader.
    Column,
    /// A V behind the leader.
    Wedge,
    /// A circle about the leader.
    Ring,
    /// Rows behind the leader.
    Grid,
}

impl ShapeKind {
    /// The name used in files.
    pub fn name(self) -> &'static str {
        match self {
            ShapeKind::Line => "line",
            ShapeKind::Column => "column",
            ShapeKind::Wedge => "wedge",
            ShapeKind::Ring => "ring",
            ShapeKind::Grid => "grid",
        }
    }
}

/// One entry of `fleet.shapes`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShapeConfig {
    /// Time this shape starts to apply [s], in [0, 3600]; the first entry must be at 0.
    pub at: f64,
    /// `line`, `column`, `wedge`, `ring` or `grid`.
    pub shape: ShapeKind,
    /// Distance between neighbouring slots [m] (default the fleet's), in [1e-3, 1e3].
    #[serde(default)]
    pub spacing: Option<f64>,
    /// Blend from the previous shape over this long [s] (default 0: a step), in [0, 3600].
    #[serde(default)]
    pub transition: f64,
    /// `wedge` only: distance back per rank [m] (default the spacing), in [1e-3, 1e3].
    #[serde(default)]
    pub depth: Option<f64>,
    /// `ring` only: radius [m] (default: neighbours `spacing` apart), in [1e-3, 1e3].
    #[serde(default)]
    pub radius: Option<f64>,
    /// `grid` only: slots per row (default ceil(sqrt(count))), 1..=count.
    #[serde(default)]
    pub columns: Option<usize>,
}

/// Why a fleet was refused: the dotted field under `fleet` and what is allowed.
#[derive(Debug, Clone, PartialEq)]
pub struct FleetError {
    /// E.g. `fleet.shapes[1].spacing`.
    pub field: String,
    /// What is wrong and what would be valid.
    pub message: String,
}

fn err(field: impl Into<String>, message: impl Into<String>) -> FleetError {
    FleetError {
        field: field.into(),
        message: message.into(),
    }
}

fn ranged(field: &str, v: f64, range: Range) -> Result<f64, FleetError> {
    range.check(v).map_err(|m| err(field, m))
}

/// Entry `i`'s start `at` of a timed list of `what`s (`shape`, `offset`), `field` its name:
/// in range, 0 for the first, and not before `busy_until` (the end of the previous one's
/// transition).
pub(crate) fn check_at(
    field: &str,
    i: usize,
    at: f64,
    busy_until: f64,
    what: &str,
) -> Result<f64, FleetError> {
    let at = ranged(field, at, TIME)?;
    if i == 0 && at != 0.0 {
        return Err(err(
            field,
            format!("the first {what} must start at 0, got {at}"),
        ));
    }
    if i > 0 && at < busy_until {
        return Err(err(
            field,
            format!(
                "must be >= {busy_until} (after the previous {what} and its transition), got {at}"
            ),
        ));
    }
    Ok(at)
}

/// One generated follower, before the scenario's shared plant and controller are added.
#[derive(Debug, Clone)]
pub struct GeneratedFollower {
    /// Initial state [x, y, v, w, th].
    pub initial: [f64; 5],
    /// Its disturbance, as a file would give it.
    pub disturbance: DisturbanceConfig,
    /// Its offsets over time.
    pub schedule: FormationSchedule,
}

/// The slots of one shape for `n` followers, in follower order; `field` names the entry.
pub fn slots(
    field: &str,
    shape: &ShapeConfig,
    n: usize,
    default_spacing: f64,
) -> Result<Vec<Vector2<f64>>, FleetError> {
    let s = match shape.spacing {
        Some(v) => ranged(&format!("{field}.spacing"), v, SPACING)?,
        None => default_spacing,
    };
    let only = |name: &str, set: bool, kind: ShapeKind| -> Result<(), FleetError> {
        if set && shape.shape != kind {
            return Err(err(
                format!("{field}.{name}"),
                format!(
                    "applies to a {} only, this shape is a {}",
                    kind.name(),
                    shape.shape.name()
                ),
            ));
        }
        Ok(())
    };
    only("depth", shape.depth.is_some(), ShapeKind::Wedge)?;
    only("radius", shape.radius.is_some(), ShapeKind::Ring)?;
    only("columns", shape.columns.is_some(), ShapeKind::Grid)?;
    let rank = |j: usize| j.div_ceil(2) as f64;
    let side = |j: usize| if j % 2 == 1 { 1.0 } else { -1.0 };
    let out = match shape.shape {
        ShapeKind::Line => (1..=n)
            .map(|j| Vector2::new(0.0, side(j) * rank(j) * s))
            .collect(),
        ShapeKind::Column => (1..=n)
            .map(|j| Vector2::new(-(j as f64) * s, 0.0))
            .collect(),
        ShapeKind::Wedge => {
            let depth = match shape.depth {
                Some(v) => ranged(&format!("{field}.depth"), v, SPACING)?,
                None => s,
            };
            (1..=n)
                .map(|j| Vector2::new(-rank(j) * depth, side(j) * rank(j) * s))
                .collect()
        }
        ShapeKind::Ring => {
            let radius = match shape.radius {
                Some(v) => ranged(&format!("{field}.radius"), v, SPACING)?,
                None if n == 1 => s,
                None => s / (2.0 * (std::f64::consts::PI / n as f64).sin()),
            };
            (0..n)
                .map(|m| {
                    let a = std::f64::consts::PI + std::f64::consts::TAU * m as f64 / n as f64;
                    Vector2::new(radius * a.cos(), radius * a.sin())
                })
                .collect()
        }
        ShapeKind::Grid => {
            let columns = match shape.columns {
                Some(c) if (1..=n).contains(&c) => c,
                Some(c) => {
                    return Err(err(
                        format!("{field}.columns"),
                        format!("must be 1..={n} (the fleet's count), got {c}"),
                    ))
                }
                None => (n as f64).sqrt().ceil() as usize,
            };
            let centre = (columns as f64 - 1.0) / 2.0;
            (0..n)
                .map(|m| {
                    let (row, col) = (m / columns, m % columns);
                    Vector2::new(-(row as f64 + 1.0) * s, (col as f64 - centre) * s)
                })
                .collect()
        }
    };
    Ok(out)
}

/// The closest pair among `points` and the leader's slot (0, 0) closer than `min`, as
/// (index a, index b, distance) with index 0 the leader and i >= 1 follower i; None when
/// every pair is at least `min` apart. O(n log n) for well-spread points (sweep along x).
pub fn first_overlap(points: &[Vector2<f64>], min: f64) -> Option<(usize, usize, f64)> {
    let mut all: Vec<(usize, Vector2<f64>)> = std::iter::once((0, Vector2::zeros()))
        .chain(points.iter().enumerate().map(|(i, p)| (i + 1, *p)))
        .collect();
    all.sort_by(|a, b| a.1.x.total_cmp(&b.1.x).then(a.0.cmp(&b.0)));
    let mut worst: Option<(usize, usize, f64)> = None;
    for i in 0..all.len() {
        for j in i + 1..all.len() {
            if all[j].1.x - all[i].1.x >= min {
                break;
            }
            let d = (all[j].1 - all[i].1).norm();
            if d < min && worst.is_none_or(|w| d < w.2) {
                let (a, b) = (all[i].0.min(all[j].0), all[i].0.max(all[j].0));
                worst = Some((a, b, d));
            }
        }
    }
    worst
}

fn slot_name(i: usize) -> String {
    if i == 0 {
        "the leader (0, 0)".to_string()
    } else {
        format!("slot {i}")
    }
}

/// The disturbance of generated follower `j` (1-based) when the fleet gives none.
pub fn cycled_disturbance(j: usize) -> DisturbanceConfig {
    DisturbanceConfig::Paper {
        index: 1 + (j - 1) % 2,
    }
}

impl FleetConfig {
    /// Checks the table and generates its followers; `leader_initial` is the leader's
    /// initial state [x, y, v, w, th].
    pub fn generate(
        &self,
        leader_initial: &[f64; 5],
    ) -> Result<Vec<GeneratedFollower>, FleetError> {
        let n = self.count;
        if !(1..=MAX_FLEET).contains(&n) {
            return Err(err(
                "fleet.count",
                format!("must be 1..={MAX_FLEET} followers, got {n}"),
            ));
        }
        let spacing = ranged("fleet.spacing", self.spacing, SPACING)?;
        let min = ranged("fleet.min_separation", self.min_separation, SEPARATION)?;
        for (i, v) in self.start_offset.iter().enumerate() {
            ranged(&format!("fleet.start_offset[{i}]"), *v, bounds::POSITION)?;
        }
        if self.shapes.is_empty() {
            return Err(err(
                "fleet.shapes",
                "needs at least one shape, e.g. [{ at = 0.0, shape = \"wedge\" }]",
            ));
        }
        if self.shapes.len() > MAX_SHAPES {
            return Err(err(
                "fleet.shapes",
                format!("at most {MAX_SHAPES} shapes, got {}", self.shapes.len()),
            ));
        }
        let work = (n as f64).powi(3) * (self.shapes.len() - 1) as f64;
        let assignment = match self.assignment {
            Some(Assignment::MinDistance) if work > ASSIGNMENT_BUDGET => {
                return Err(err(
                    "fleet.assignment",
                    format!(
                        "min-distance for {n} followers and {} changes of shape costs {work:.1e} \
                         steps, more than the {ASSIGNMENT_BUDGET:.0e} allowed: use \
                         \"slot-order\", fewer followers or fewer shapes",
                        self.shapes.len() - 1
                    ),
                ))
            }
            Some(a) => a,
            None if work > ASSIGNMENT_BUDGET => Assignment::SlotOrder,
            None => Assignment::MinDistance,
        };
        let mut per_shape: Vec<(f64, f64, Vec<Vector2<f64>>)> =
            Vec::with_capacity(self.shapes.len());
        let mut busy_until = f64::NEG_INFINITY;
        for (k, shape) in self.shapes.iter().enumerate() {
            let field = format!("fleet.shapes[{k}]");
            let at = check_at(&format!("{field}.at"), k, shape.at, busy_until, "shape")?;
            let transition = ranged(&format!("{field}.transition"), shape.transition, TIME)?;
            busy_until = at + transition;
            let points = slots(&field, shape, n, spacing)?;
            for (i, p) in points.iter().enumerate() {
                for (c, v) in [p.x, p.y].into_iter().enumerate() {
                    if bounds::POSITION.check(v).is_err() {
                        return Err(err(
                            field.clone(),
                            format!(
                                "slot {} lies at {v} m in coordinate {c}, beyond the offsets' \
                                 [-1e4, 1e4] m: use a smaller spacing or fewer followers",
                                i + 1
                            ),
                        ));
                    }
                }
            }
            if let Some((a, b, d)) = first_overlap(&points, min) {
                let hint = match shape.shape {
                    ShapeKind::Ring if n >= 2 => format!(
                        "; a ring of {n} slots {min} m apart needs a radius of at least {:.4} m",
                        (min / (2.0 * (std::f64::consts::PI / n as f64).sin())).max(min)
                    ),
                    _ => format!("; use a spacing of at least {min} m"),
                };
                return Err(err(
                    field,
                    format!(
                        "this {} of {n} slots has {} and {} {d:.4} m apart, closer than \
                         fleet.min_separation = {min} m{hint}",
                        shape.shape.name(),
                        slot_name(a),
                        slot_name(b),
                    ),
                ));
            }
            let points = match (per_shape.last(), assignment) {
                (Some((_, _, before)), Assignment::MinDistance) => {
                    let take = crate::assignment::min_total_squared_distance(before, &points);
                    take.iter().map(|&j| points[j]).collect()
                }
                _ => points,
            };
            per_shape.push((at, transition, points));
        }
        let (x0, y0, th0) = (leader_initial[0], leader_initial[1], leader_initial[4]);
        let followers = (0..n)
            .map(|i| {
                let first = per_shape[0].2[i];
                GeneratedFollower {
                    initial: [
                        x0 + first.x + self.start_offset[0],
                        y0 + first.y + self.start_offset[1],
                        0.0,
                        0.0,
                        th0,
                    ],
                    disturbance: self
                        .disturbance
                        .clone()
                        .unwrap_or_else(|| cycled_disturbance(i + 1)),
                    schedule: FormationSchedule::new(
                        per_shape
                            .iter()
                            .map(|(at, transition, points)| OffsetChange {
                                at: *at,
                                offset: points[i],
                                transition: *transition,
                            })
                            .collect(),
                    ),
                }
            })
            .collect();
        Ok(followers)
    }
}

/// System ids for `count` followers of a leader with id `leader`: leader + 1, leader + 2, ...
/// wrapping from 254 to 1, never 0, the ground station's 255 nor the leader's; None when
/// there are more followers than ids (253 at most).
pub fn assign_ids(leader: u8, count: usize) -> Option<Vec<u8>> {
    let free: Vec<u8> = (1..=254u8)
        .map(|k| ((leader as u16 - 1 + k as u16) % 254 + 1) as u8)
        .filter(|&id| id != leader)
        .collect();
    (count <= free.len()).then(|| free[..count].to_vec())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector4;

    fn fleet(count: usize, shapes: &str) -> Result<Vec<GeneratedFollower>, FleetError> {
        let text = format!("count = {count}\nshapes = {shapes}\n");
        let f: FleetConfig = toml::from_str(&text).expect("parses");
        f.generate(&[0.0; 5])
    }

    #[test]
    fn wedge_to_line_of_two_is_the_papers_switch() {
        let f = fleet(
            2,
            r#"[{ at = 0.0, shape = "wedge", spacing = 0.5 }, { at = 15.0, shape = "line", spacing = 0.6 }]"#,
        )
        .unwrap();
        let paper = crate::config::Scenario::paper();
        for (g, p) in f.iter().zip(&paper.followers) {
            assert_eq!(g.schedule, p.schedule);
        }
        assert!(matches!(
            f[0].disturbance,
            DisturbanceConfig::Paper { index: 1 }
        ));
        assert!(matches!(
            f[1].disturbance,
            DisturbanceConfig::Paper { index: 2 }
        ));
        assert_eq!(f[0].initial, [-0.5, 0.5, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn shapes_place_their_slots() {
        let at = |shape: &str, n: usize| -> Vec<Vector2<f64>> {
            fleet(n, &format!("[{{ at = 0.0, {shape} }}]"))
                .unwrap()
                .iter()
                .map(|g| g.schedule.changes()[0].offset)
                .collect()
        };
        assert_eq!(
            at("shape = \"column\", spacing = 1.0", 2),
            vec![Vector2::new(-1.0, 0.0), Vector2::new(-2.0, 0.0)]
        );
        let grid = at("shape = \"grid\", spacing = 1.0", 4);
        assert_eq!(grid[0], Vector2::new(-1.0, -0.5));
        assert_eq!(grid[3], Vector2::new(-2.0, 0.5));
        let ring = at("shape = \"ring\", spacing = 0.5", 100);
        let chord = (ring[1] - ring[0]).norm();
        assert!((chord - 0.5).abs() < 1e-12, "{chord}");
        assert!((ring[0] - Vector2::new(-ring[0].norm(), 0.0)).norm() < 1e-12);
    }

    #[test]
    fn overlapping_or_unfitting_slots_are_refused_by_name() {
        let e = fleet(3, r#"[{ at = 0.0, shape = "line", spacing = 0.1 }]"#).unwrap_err();
        assert_eq!(e.field, "fleet.shapes[0]");
        assert!(
            e.message.contains("0.1000 m apart") && e.message.contains("min_separation = 0.2"),
            "{}",
            e.message
        );
        let e = fleet(1000, r#"[{ at = 0.0, shape = "ring", radius = 5.0 }]"#).unwrap_err();
        assert!(
            e.message.contains("ring of 1000") && e.message.contains("radius of at least"),
            "{}",
            e.message
        );
        let e = fleet(
            4,
            r#"[{ at = 0.0, shape = "wedge" }, { at = 5.0, shape = "ring", radius = 0.1 }]"#,
        )
        .unwrap_err();
        assert_eq!(e.field, "fleet.shapes[1]");
        assert!(e.message.contains("the leader"), "{}", e.message);
    }

    #[test]
    fn bad_counts_and_fields_are_refused() {
        let e = fleet(0, r#"[{ at = 0.0, shape = "line" }]"#).unwrap_err();
        assert_eq!(e.field, "fleet.count");
        assert!(e.message.contains("1..=10000"), "{}", e.message);
        let e = fleet(20_000, r#"[{ at = 0.0, shape = "line" }]"#).unwrap_err();
        assert_eq!(e.field, "fleet.count");
        let e = fleet(2, r#"[{ at = 1.0, shape = "line" }]"#).unwrap_err();
        assert_eq!(e.field, "fleet.shapes[0].at");
        let e = fleet(2, r#"[{ at = 0.0, shape = "line", radius = 3.0 }]"#).unwrap_err();
        assert_eq!(e.field, "fleet.shapes[0].radius");
        let e = fleet(2, r#"[{ at = 0.0, shape = "grid", columns = 0 }]"#).unwrap_err();
        assert_eq!(e.field, "fleet.shapes[0].columns");
        let e = fleet(2, r#"[{ at = 0.0, shape = "line", spacing = nan }]"#).unwrap_err();
        assert_eq!(e.field, "fleet.shapes[0].spacing");
        let e = fleet(
            2,
            r#"[{ at = 0.0, shape = "line" }, { at = 4.0, shape = "wedge", transition = 2.0 }, { at = 5.0, shape = "line" }]"#,
        )
        .unwrap_err();
        assert_eq!(e.field, "fleet.shapes[2].at");
        let e = fleet(2, "[]").unwrap_err();
        assert_eq!(e.field, "fleet.shapes");
        // The least-distance assignment past its budget: refused when asked for, slot order
        // when not.
        let two = r#"[{ at = 0.0, shape = "grid" }, { at = 5.0, shape = "line" }]"#;
        let text = format!("count = 1300\nassignment = \"min-distance\"\nshapes = {two}\n");
        let f: FleetConfig = toml::from_str(&text).unwrap();
        let e = f.generate(&[0.0; 5]).unwrap_err();
        assert_eq!(e.field, "fleet.assignment");
        assert!(e.message.contains("slot-order"), "{}", e.message);
        let big = fleet(1300, two).unwrap();
        assert_eq!(big[7].schedule.changes()[1].offset, Vector2::new(0.0, -2.0));
    }

    #[test]
    fn ids_follow_the_leader_and_skip_reserved_ones() {
        assert_eq!(assign_ids(1, 3), Some(vec![2, 3, 4]));
        assert_eq!(assign_ids(253, 3), Some(vec![254, 1, 2]));
        let all = assign_ids(1, 253).unwrap();
        assert_eq!((all[0], all[252]), (2, 254));
        let mid = assign_ids(100, 253).unwrap();
        assert!(!mid.contains(&100) && !mid.contains(&0) && !mid.contains(&255));
        assert_eq!(assign_ids(1, 254), None);
    }

    /// The smallest distance between two followers along the blend from one shape to the
    /// next (offsets on straight lines, on one schedule), and the smaller of the two shapes'
    /// own smallest distances.
    fn blend_separation(f: &[GeneratedFollower]) -> (f64, f64) {
        let at = |u: f64| -> Vec<Vector2<f64>> {
            f.iter()
                .map(|g| {
                    let c = g.schedule.changes();
                    c[0].offset + (c[1].offset - c[0].offset) * u
                })
                .collect()
        };
        let closest = |p: &[Vector2<f64>]| crate::separation::closest_pair(p).unwrap().2;
        let ends = closest(&at(0.0)).min(closest(&at(1.0)));
        let along = (0..=400)
            .map(|k| closest(&at(k as f64 / 400.0)))
            .fold(f64::INFINITY, f64::min);
        (along, ends)
    }

    #[test]
    fn min_distance_assignment_keeps_followers_apart_along_a_change_of_shape() {
        let kinds = ["line", "column", "wedge", "ring", "grid"];
        let mut crossed = 0;
        for a in kinds {
            for b in kinds {
                let shapes = format!(
                    "[{{ at = 0.0, shape = \"{a}\" }}, {{ at = 5.0, shape = \"{b}\", transition = 2.0 }}]"
                );
                let min = fleet(12, &shapes).unwrap();
                let (along, ends) = blend_separation(&min);
                // The CAPT bound: at least the ends' smallest distance over sqrt 2.
                assert!(
                    along >= ends / 2f64.sqrt() - 1e-9,
                    "{a} -> {b}: {along} along, {ends} at the ends"
                );
                let text = format!("count = 12\nassignment = \"slot-order\"\nshapes = {shapes}\n");
                let f: FleetConfig = toml::from_str(&text).unwrap();
                let (along, ends) = blend_separation(&f.generate(&[0.0; 5]).unwrap());
                if along < ends / 2f64.sqrt() {
                    crossed += 1;
                }
            }
        }
        // Slot order brings some pairs of shapes closer than the bound (e.g. line -> column).
        assert!(crossed > 0);
        // A single shape has nothing to assign: slot order.
        let one = fleet(5, r#"[{ at = 0.0, shape = "ring" }]"#).unwrap();
        let text =
            "count = 5\nassignment = \"slot-order\"\nshapes = [{ at = 0.0, shape = \"ring\" }]\n";
        let f: FleetConfig = toml::from_str(text).unwrap();
        for (x, y) in one.iter().zip(f.generate(&[0.0; 5]).unwrap()) {
            assert_eq!(x.schedule, y.schedule);
        }
    }

    #[test]
    fn overlap_search_finds_the_closest_pair() {
        let pts = [
            Vector2::new(1.0, 0.0),
            Vector2::new(5.0, 0.0),
            Vector2::new(5.05, 0.0),
        ];
        let (a, b, d) = first_overlap(&pts, 0.2).unwrap();
        assert_eq!((a, b), (2, 3));
        assert!((d - 0.05).abs() < 1e-12);
        assert!(first_overlap(&pts, 0.01).is_none());
    }

    fn scenario(fleet: &str) -> Result<crate::config::Scenario, crate::ConfigError> {
        let text = crate::config::PAPER_TOML
            .split("[[followers]]")
            .next()
            .unwrap()
            .to_string()
            + fleet;
        crate::config::Scenario::from_toml_str(&text, std::path::Path::new("fleet.toml"))
    }

    #[test]
    fn fleets_in_a_scenario_get_ids_starts_and_disturbances() {
        let s = scenario(
            "[fleet]\ncount = 4\nstart_offset = [-0.1, 0.0]\nshapes = [{ at = 0.0, shape = \"column\" }]\n",
        )
        .unwrap();
        let ids: Vec<u8> = s.followers.iter().map(|f| f.robot.system_id).collect();
        assert_eq!(ids, vec![2, 3, 4, 5]);
        assert!(s.check_wire().is_ok());
        let x0 = &s.followers[1].robot.vehicle.initial;
        assert_eq!((x0.x, x0.y), (-1.0 - 0.1, 0.0));
        assert_eq!(
            s.followers[2].robot.vehicle.disturbance,
            vehicle_sim::Disturbance::paper(1)
        );
        assert_eq!(
            s.followers[3].robot.vehicle.disturbance,
            vehicle_sim::Disturbance::paper(2)
        );
        assert_eq!(s.simulate_predictors, crate::PredictorKind::ALL.to_vec());
    }

    #[test]
    fn a_fleet_beyond_the_id_space_runs_on_virtual_time_only() {
        let s =
            scenario("[fleet]\ncount = 300\nshapes = [{ at = 0.0, shape = \"grid\" }]\n").unwrap();
        assert!(s.followers.iter().all(|f| f.robot.system_id == 0));
        let e = s.check_wire().unwrap_err().to_string();
        assert!(
            e.starts_with("fleet.toml: field `fleet.count`")
                && e.contains("300 followers")
                && e.contains("at most 253"),
            "{e}"
        );
        let s =
            scenario("[fleet]\ncount = 253\nshapes = [{ at = 0.0, shape = \"grid\" }]\n").unwrap();
        assert!(s.check_wire().is_ok());
    }

    #[test]
    fn scenario_level_fleet_errors_name_the_file_and_field() {
        for (fleet, field) in [
            ("[fleet]\ncount = 0\nshapes = [{ at = 0.0, shape = \"line\" }]\n", "fleet.count"),
            (
                "[fleet]\ncount = 20000\nshapes = [{ at = 0.0, shape = \"line\" }]\n",
                "fleet.count",
            ),
            (
                "[fleet]\ncount = 3\nspacing = 0.1\nshapes = [{ at = 0.0, shape = \"line\" }]\n",
                "fleet.shapes[0]",
            ),
            (
                "[fleet]\ncount = 3\nshapes = [{ at = 0.0, shape = \"line\" }]\n[[followers]]\ninitial = [0.0, 0.0, 0.0, 0.0, 0.0]\nformation = [{ at = 0.0, offset = [1.0, 1.0] }]\n",
                "followers",
            ),
            (
                "[fleet]\ncount = 3\nshapes = [{ at = 0.0, shape = \"hexagon\" }]\n",
                "",
            ),
        ] {
            let e = scenario(fleet).unwrap_err().to_string();
            assert!(
                e.starts_with("fleet.toml") && e.contains(&format!("`{field}")),
                "{fleet}: {e}"
            );
        }
    }

    #[test]
    fn an_empty_predictor_list_is_refused() {
        let text = crate::config::PAPER_TOML.replacen(
            "predictor = \"robust\"",
            "predictor = \"robust\"\npredictors = []",
            1,
        );
        let e = crate::config::Scenario::from_toml_str(&text, std::path::Path::new("p.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("`predictors`") && e.contains("at least one"),
            "{e}"
        );
    }

    #[test]
    fn references_parse_from_files() {
        let with = |r: &str| {
            let text = crate::config::PAPER_TOML.replacen(
                "reference = { kind = \"circle\", radius = 1.0, rate = 0.2 }",
                r,
                1,
            );
            crate::config::Scenario::from_toml_str(&text, std::path::Path::new("r.toml"))
        };
        let s = with("reference = { kind = \"line\", speed = 0.2, heading = 0.5 }").unwrap();
        assert!((s.reference.at(10.0)[0] - 2.0 * 0.5f64.cos()).abs() < 1e-12);
        let s = with("reference = { kind = \"figure-eight\", size = 1.5, rate = 0.2 }").unwrap();
        assert!(matches!(
            s.reference,
            crate::config::Reference::FigureEight { .. }
        ));
        let s = with(
            "reference = { kind = \"waypoints\", points = [[0.0, 0.0], [3.0, 4.0]], speed = 0.5 }",
        )
        .unwrap();
        assert_eq!(s.reference.at(2.0), Vector4::new(0.6, 0.8, 0.3, 0.4));
        let e = with("reference = { kind = \"waypoints\", points = [[0.0, 0.0]], speed = 0.5 }")
            .unwrap_err()
            .to_string();
        assert!(e.contains("`leader.reference.points`"), "{e}");
        let e = with("reference = { kind = \"line\", speed = -1.0 }")
            .unwrap_err()
            .to_string();
        assert!(e.contains("`leader.reference.speed`"), "{e}");
    }
}
