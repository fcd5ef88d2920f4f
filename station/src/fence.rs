//! The scenario's geofence (`[fence]`): a simple polygon about `home` with a margin. The
//! allowed region is the polygon's inside at least `margin` metres from its edges. This
//! module holds the checked polygon and its geometry; the ground station uses it to keep
//! setpoints inside and to hold a vehicle that is outside.
//!
//! As written:
//! ```toml
//! [fence]
//! polygon = [[-20.0, -20.0], [-20.0, 20.0], [20.0, 20.0], [20.0, -20.0]] # x north, y east [m]
//! # or: polygon_latlon = [[-35.3634, 149.1650], ...]                   # degrees, WGS84
//! margin = 1.0                                                         # [m], default 1
//! ```

use proto::rover::Home;
use serde::Deserialize;

/// The most vertices a fence may have: what a telemetry radio's mission upload and the
/// autopilots' fence storage take without trouble (ArduPilot keeps polygon fences in its
/// mission storage, a few hundred items on a rover board).
pub const MAX_VERTICES: usize = 64;

/// The margin when the file gives none [m].
pub const DEFAULT_MARGIN: f64 = 1.0;

/// `[fence]` as written.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct FenceConfig {
    /// Vertices in metres about `home`, `[x north, y east]`, in order around the polygon
    /// (either direction), 3 to [`MAX_VERTICES`]; the polygon closes by itself.
    #[serde(default)]
    pub polygon: Option<Vec<Vec<f64>>>,
    /// Or the vertices as `[lat, lon]` degrees (WGS84), as a ground station's map gives them.
    #[serde(default)]
    pub polygon_latlon: Option<Vec<Vec<f64>>>,
    /// How far inside the polygon the vehicles are kept [m], >= 0 (default [`DEFAULT_MARGIN`]).
    #[serde(default)]
    pub margin: Option<f64>,
}

/// A checked fence: a simple polygon (no edge crosses another, non-zero area), its vertices
/// counter-clockwise in the local (x north, y east) frame about `home`, and its margin.
#[derive(Debug, Clone, PartialEq)]
pub struct Fence {
    vertices: Vec<[f64; 2]>,
    margin: f64,
}

impl FenceConfig {
    /// Checks the fence; errors name the field (`fence.polygon[2]`) and what is allowed.
    pub fn check(&self, home: &Home) -> Result<Fence, (String, String)> {
        let (field, raw, latlon) =
            match (&self.polygon, &self.polygon_latlon) {
                (Some(p), None) => ("fence.polygon", p, false),
                (None, Some(p)) => ("fence.polygon_latlon", p, true),
                (Some(_), Some(_)) => return Err((
                    "fence".into(),
                    "give `polygon` (metres about home) or `polygon_latlon` (degrees), not both"
                        .into(),
                )),
                (None, None) => {
                    return Err((
                        "fence".into(),
                        "needs `polygon = [[x, y], ...]` (metres about home) or \
                     `polygon_latlon = [[lat, lon], ...]`"
                            .into(),
                    ))
                }
            };
        if raw.len() < 3 || raw.len() > MAX_VERTICES {
            return Err((
                field.into(),
                format!("needs 3 to {MAX_VERTICES} vertices, got {}", raw.len()),
            ));
        }
        let mut vertices = Vec::with_capacity(raw.len());
        for (i, v) in raw.iter().enumerate() {
            let at = format!("{field}[{i}]");
            let [a, b] = v[..] else {
                return Err((
                    at,
                    format!("must be a pair of numbers, got {} of them", v.len()),
                ));
            };
            if latlon {
                if !(a.is_finite() && (-90.0..=90.0).contains(&a)) {
                    return Err((at, format!("latitude must be in [-90, 90], got {a}")));
                }
                if !(b.is_finite() && (-180.0..=180.0).contains(&b)) {
                    return Err((at, format!("longitude must be in [-180, 180], got {b}")));
                }
                let (x, y) = home.to_local(a, b);
                if x.abs() > 1e5 || y.abs() > 1e5 {
                    return Err((
                        at,
                        format!(
                            "is {:.0} km from home: a fence must lie within 100 km of it",
                            x.hypot(y) / 1e3
                        ),
                    ));
                }
                vertices.push([x, y]);
            } else {
                if !(a.is_finite() && b.is_finite() && a.abs() <= 1e5 && b.abs() <= 1e5) {
                    return Err((
                        at,
                        format!("must be finite metres within 100 km of home, got [{a}, {b}]"),
                    ));
                }
                vertices.push([a, b]);
            }
        }
        let margin = self.margin.unwrap_or(DEFAULT_MARGIN);
        if !(margin.is_finite() && margin >= 0.0) {
            return Err((
                "fence.margin".into(),
                format!("must be a finite number of metres >= 0, got {margin}"),
            ));
        }
        Fence::new(vertices, margin).map_err(|m| (field.to_string(), m))
    }
}

impl Fence {
    /// A fence from its vertices (either direction) and margin, checked: non-zero area, no two
    /// edges crossing or touching except neighbours at their shared vertex, and an allowed
    /// region left once the margin is taken off.
    pub fn new(mut vertices: Vec<[f64; 2]>, margin: f64) -> Result<Self, String> {
        let area = signed_area(&vertices);
        if area.abs() < 1e-6 {
            return Err("encloses no area (its vertices are on one line or repeated)".into());
        }
        if area < 0.0 {
            vertices.reverse();
        }
        let n = vertices.len();
        for i in 0..n {
            for j in i + 1..n {
                let neighbours = j == i + 1 || (i == 0 && j == n - 1);
                if neighbours {
                    continue;
                }
                let (a, b) = (vertices[i], vertices[(i + 1) % n]);
                let (c, d) = (vertices[j], vertices[(j + 1) % n]);
                if segments_meet(a, b, c, d) {
                    return Err(format!(
                        "is not a simple polygon: its edge {i}-{} meets its edge {j}-{}",
                        (i + 1) % n,
                        (j + 1) % n
                    ));
                }
            }
        }
        let fence = Self { vertices, margin };
        if !(0..n).any(|i| {
            // Some point just inside an edge's middle, `margin` in, must be allowed; a
            // polygon narrower everywhere than twice the margin leaves nothing.
            let (a, b) = (fence.vertices[i], fence.vertices[(i + 1) % n]);
            let (mx, my) = ((a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0);
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            let len = dx.hypot(dy);
            // Counter-clockwise: the inside is on the left of each edge.
            let p = [
                mx - dy / len * (margin + 1e-3),
                my + dx / len * (margin + 1e-3),
            ];
            fence.allows(p)
        }) {
            return Err(format!(
                "leaves no room inside once the margin of {margin} m is taken off its edges"
            ));
        }
        Ok(fence)
    }

    /// The vertices, counter-clockwise, x north and y east [m] about home.
    pub fn vertices_local(&self) -> &[[f64; 2]] {
        &self.vertices
    }

    /// The vertices as (lat, lon) degrees about `home`, in the order of
    /// [`Fence::vertices_local`].
    pub fn vertices_geodetic(&self, home: &Home) -> Vec<(f64, f64)> {
        self.vertices
            .iter()
            .map(|v| home.to_geodetic(v[0], v[1]))
            .collect()
    }

    /// How far inside the polygon the vehicles are kept [m].
    pub fn margin(&self) -> f64 {
        self.margin
    }

    /// True if `p` is inside the polygon (on an edge counts as inside).
    pub fn contains(&self, p: [f64; 2]) -> bool {
        if self.distance_to_edges(p) < 1e-12 {
            return true;
        }
        // Crossing number of a ray towards +x.
        let n = self.vertices.len();
        let mut inside = false;
        for i in 0..n {
            let (a, b) = (self.vertices[i], self.vertices[(i + 1) % n]);
            if (a[1] > p[1]) != (b[1] > p[1]) {
                let x = a[0] + (p[1] - a[1]) / (b[1] - a[1]) * (b[0] - a[0]);
                if x > p[0] {
                    inside = !inside;
                }
            }
        }
        inside
    }

    /// The distance from `p` to the polygon's nearest edge [m], inside or out.
    pub fn distance_to_edges(&self, p: [f64; 2]) -> f64 {
        let n = self.vertices.len();
        (0..n)
            .map(|i| {
                let c = closest_on_segment(self.vertices[i], self.vertices[(i + 1) % n], p);
                (c[0] - p[0]).hypot(c[1] - p[1])
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// True if `p` is in the allowed region: inside, and at least the margin from every edge
    /// (1 mm of rounding allowed).
    pub fn allows(&self, p: [f64; 2]) -> bool {
        self.contains(p) && self.distance_to_edges(p) >= self.margin - 1e-3
    }

    /// `p` itself when allowed, else the nearest allowed point found: each edge's nearest
    /// point to `p` moved the margin (and 1 mm) inward, square to the edge; at a vertex, also
    /// along the bisector of its two edges. None when no such point is allowed (a region
    /// whose nearest part to `p` is a narrow concave corner): the caller then sends nothing.
    /// What comes back is always [`Fence::allows`]ed.
    pub fn clamp(&self, p: [f64; 2]) -> Option<[f64; 2]> {
        if self.allows(p) {
            return Some(p);
        }
        let n = self.vertices.len();
        let inset = self.margin + 1e-3;
        let inward = |a: [f64; 2], b: [f64; 2]| {
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            let len = dx.hypot(dy);
            // Counter-clockwise: the inside is on the left of each edge.
            [-dy / len, dx / len]
        };
        let mut best: Option<([f64; 2], f64)> = None;
        let mut consider = |c: [f64; 2]| {
            let d = (c[0] - p[0]).hypot(c[1] - p[1]);
            if best.is_none_or(|b| d < b.1) && self.allows(c) {
                best = Some((c, d));
            }
        };
        for i in 0..n {
            let (a, b) = (self.vertices[i], self.vertices[(i + 1) % n]);
            let q = closest_on_segment(a, b, p);
            let m = inward(a, b);
            consider([q[0] + m[0] * inset, q[1] + m[1] * inset]);
            // The vertex a, between the previous edge and this one.
            let prev = self.vertices[(i + n - 1) % n];
            let (m0, m1) = (inward(prev, a), m);
            let (bx, by) = (m0[0] + m1[0], m0[1] + m1[1]);
            let cos_half = ((1.0 + m0[0] * m1[0] + m0[1] * m1[1]) / 2.0).sqrt();
            let len = bx.hypot(by);
            if len > 1e-9 && cos_half > 1e-6 {
                let k = inset / cos_half / len;
                consider([a[0] + bx * k, a[1] + by * k]);
            }
        }
        best.map(|b| b.0)
    }
}

/// The polygon's signed area (positive counter-clockwise).
fn signed_area(v: &[[f64; 2]]) -> f64 {
    let n = v.len();
    (0..n)
        .map(|i| {
            let (a, b) = (v[i], v[(i + 1) % n]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum::<f64>()
        / 2.0
}

/// The point of segment `a`-`b` nearest to `p`.
pub(crate) fn closest_on_segment(a: [f64; 2], b: [f64; 2], p: [f64; 2]) -> [f64; 2] {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    if len2 == 0.0 {
        return a;
    }
    let t = (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0);
    [a[0] + t * dx, a[1] + t * dy]
}

/// Orientation of `c` about the line `a`-`b`: >0 left, <0 right, 0 on it.
fn orient(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

/// True if segments `a`-`b` and `c`-`d` share a point.
fn segments_meet(a: [f64; 2], b: [f64; 2], c: [f64; 2], d: [f64; 2]) -> bool {
    let on = |p: [f64; 2], q: [f64; 2], r: [f64; 2]| {
        let c = closest_on_segment(p, q, r);
        (c[0] - r[0]).hypot(c[1] - r[1]) < 1e-9
    };
    let (d1, d2) = (orient(a, b, c), orient(a, b, d));
    let (d3, d4) = (orient(c, d, a), orient(c, d, b));
    ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0))
        && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0))
        || on(a, b, c)
        || on(a, b, d)
        || on(c, d, a)
        || on(c, d, b)
}

#[cfg(test)]
mod clamp_tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn a_point_outside_comes_back_to_the_nearest_allowed_point() {
        let f = Fence::new(
            vec![[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]],
            1.0,
        )
        .unwrap();
        assert_eq!(f.clamp([5.0, 5.0]), Some([5.0, 5.0]));
        let c = f.clamp([5.0, 12.0]).unwrap();
        assert!(
            (c[0] - 5.0).abs() < 1e-9 && (c[1] - (9.0 - 1e-3)).abs() < 1e-9,
            "{c:?}"
        );
        // Beyond a corner: the corner of the allowed square.
        let c = f.clamp([12.0, 12.0]).unwrap();
        assert!(
            (c[0] - 9.0).abs() < 2e-3 && (c[1] - 9.0).abs() < 2e-3,
            "{c:?}"
        );
        // Inside the polygon but within the margin.
        let c = f.clamp([0.5, 5.0]).unwrap();
        assert!(f.allows(c) && (c[0] - 1.001).abs() < 1e-9, "{c:?}");
    }

    proptest! {
        #[test]
        fn whatever_comes_back_is_allowed(x in -30.0f64..30.0, y in -30.0f64..30.0) {
            // A concave L.
            let f = Fence::new(
                vec![[0.0, 0.0], [20.0, 0.0], [20.0, 8.0], [8.0, 8.0], [8.0, 20.0], [0.0, 20.0]],
                1.5,
            )
            .unwrap();
            let c = f.clamp([x, y]);
            prop_assert!(c.is_some());
            prop_assert!(f.allows(c.unwrap()));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(margin: f64) -> Fence {
        Fence::new(
            vec![[-10.0, -10.0], [-10.0, 10.0], [10.0, 10.0], [10.0, -10.0]],
            margin,
        )
        .unwrap()
    }

    #[test]
    fn a_square_contains_its_inside_and_allows_what_clears_the_margin() {
        let f = square(1.0);
        // Given clockwise, kept counter-clockwise.
        assert!(signed_area(f.vertices_local()) > 0.0);
        assert!(f.contains([0.0, 0.0]) && f.contains([10.0, 0.0]));
        assert!(!f.contains([10.1, 0.0]) && !f.contains([0.0, -11.0]));
        assert!(f.allows([8.9, 8.9]) && !f.allows([9.5, 0.0]) && !f.allows([12.0, 0.0]));
        assert!((f.distance_to_edges([0.0, 0.0]) - 10.0).abs() < 1e-12);
        assert!((f.distance_to_edges([13.0, 14.0]) - 5.0).abs() < 1e-12);
    }

    #[test]
    fn a_concave_polygon_keeps_its_notch_outside() {
        // A U: the notch between x in (-2, 2), y > 0 is outside.
        let u = Fence::new(
            vec![
                [-6.0, -6.0],
                [6.0, -6.0],
                [6.0, 6.0],
                [2.0, 6.0],
                [2.0, 0.0],
                [-2.0, 0.0],
                [-2.0, 6.0],
                [-6.0, 6.0],
            ],
            0.5,
        )
        .unwrap();
        assert!(!u.contains([0.0, 3.0]) && u.contains([0.0, -3.0]) && u.contains([4.0, 3.0]));
    }

    #[test]
    fn bad_polygons_are_refused_with_why() {
        let bow = Fence::new(vec![[0.0, 0.0], [2.0, 2.0], [2.0, 0.0], [0.0, 1.0]], 0.0);
        assert!(bow.unwrap_err().contains("not a simple polygon"));
        let line = Fence::new(vec![[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]], 0.0);
        assert!(line.unwrap_err().contains("no area"));
        let narrow = Fence::new(vec![[0.0, 0.0], [10.0, 0.0], [10.0, 1.0], [0.0, 1.0]], 1.0);
        assert!(narrow.unwrap_err().contains("no room"));
    }

    #[test]
    fn the_file_form_is_checked_field_by_field() {
        let home = Home::SITL;
        let cfg = |p: Option<Vec<Vec<f64>>>, ll: Option<Vec<Vec<f64>>>, m: Option<f64>| {
            FenceConfig {
                polygon: p,
                polygon_latlon: ll,
                margin: m,
            }
            .check(&home)
        };
        let sq = vec![
            vec![0.0, 0.0],
            vec![0.0, 5.0],
            vec![5.0, 5.0],
            vec![5.0, 0.0],
        ];
        assert_eq!(
            cfg(Some(sq.clone()), None, None).unwrap().margin(),
            DEFAULT_MARGIN
        );
        assert_eq!(cfg(None, None, None).unwrap_err().0, "fence");
        assert_eq!(
            cfg(Some(sq.clone()), Some(sq.clone()), None).unwrap_err().0,
            "fence"
        );
        let (field, msg) = cfg(Some(vec![vec![0.0, 0.0], vec![1.0]]), None, None).unwrap_err();
        assert_eq!(
            (field.as_str(), msg.contains("3 to 64")),
            ("fence.polygon", true)
        );
        let mut bad = sq.clone();
        bad[2] = vec![5.0];
        assert_eq!(
            cfg(Some(bad), None, None).unwrap_err().0,
            "fence.polygon[2]"
        );
        assert_eq!(
            cfg(Some(sq.clone()), None, Some(-1.0)).unwrap_err().0,
            "fence.margin"
        );
        // The same square by latitude and longitude comes back to the same metres.
        let ll: Vec<Vec<f64>> = sq
            .iter()
            .map(|v| {
                let (lat, lon) = home.to_geodetic(v[0], v[1]);
                vec![lat, lon]
            })
            .collect();
        let f = cfg(None, Some(ll), Some(0.5)).unwrap();
        let m = cfg(Some(sq), None, Some(0.5)).unwrap();
        for (a, b) in f.vertices_local().iter().zip(m.vertices_local()) {
            assert!((a[0] - b[0]).abs() < 1e-6 && (a[1] - b[1]).abs() < 1e-6);
        }
        let (field, msg) = cfg(None, Some(vec![vec![91.0, 0.0]; 3]), None).unwrap_err();
        assert!(field == "fence.polygon_latlon[0]" && msg.contains("latitude"));
    }
}
