//! ArduPilot Rover's polygon fence on the `ardupilot-rover` profile ([`crate::stock`]): the
//! mission protocol's upload as the firmware answers it (`MissionItemProtocol`,
//! `MissionItemProtocol_Fence`, `AC_PolyFence_loader`), the `FENCE_*` parameters, and the
//! keeping: AC_Avoid's speed limit towards each edge of the polygon
//! ([`AvoidLimits`], applied by [`crate::stock_law::StockRoverLaw`]) and the breach check
//! that puts it in HOLD. Pure: the profile hands it messages, the position and the time.
//!
//! Upload (per mission type, as the firmware keeps one protocol per type): `MISSION_COUNT`
//! starts it (again, from the same sender; DENIED from another while one runs; NO_SPACE over
//! [`FENCE_MAX_ITEMS`]; a count of 0 clears and is ACCEPTED at once) and `MISSION_REQUEST_INT`
//! asks for item 0; each `MISSION_ITEM_INT` of the asked `seq` is taken and the next asked for
//! (another `seq`: INVALID_SEQUENCE, the upload goes on; from another sender: DENIED; none
//! being received: ERROR); a request unanswered for 1 s is sent again, 8 s without an item
//! end it (OPERATION_CANCELLED, "Fence upload timeout"). A FENCE item in a frame that is not
//! global is UNSUPPORTED_FRAME, a non-finite param1 or a vertex count outside 0-255
//! INVALID_PARAM1, and those end the upload; after the last one the fence is checked as
//! `AC_PolyFence_loader::write_fence` does (each inclusion polygon of at least 3 vertices,
//! each vertex carrying the polygon's count): ERROR if not, else stored and ACCEPTED. Types
//! MISSION and RALLY are taken and stored alike (not executed); any other UNSUPPORTED.
//!
//! The profile keeps inclusion polygons (5001) and takes a return point (5000); exclusion
//! polygons and circles, which the firmware also keeps, are answered UNSUPPORTED.

use crate::inbox::Peer;
use crate::stock::local_of;
use proto::dialect::{
    MavCmd, MavFrame, MavMissionResult, MavMissionType, MavParamType, MavSeverity,
    MISSION_ACK_DATA, MISSION_ITEM_INT_DATA, MISSION_REQUEST_INT_DATA,
};
use proto::rover::Home;
use proto::MavMessage;
use serde::Serialize;

/// ArduPilot Rover's fence parameters with their defaults (`AC_Fence.cpp`): `FENCE_ENABLE` 0
/// (off), `FENCE_TYPE` 6 (circle and polygon, Rover's `AC_FENCE_TYPE_DEFAULT`),
/// `FENCE_ACTION` 1 (RTL), `FENCE_MARGIN` 2 m.
pub const ARDUPILOT_FENCE_PARAMS: [(&str, f64, MavParamType); 4] = [
    ("FENCE_ENABLE", 0.0, MavParamType::MAV_PARAM_TYPE_INT8),
    ("FENCE_TYPE", 6.0, MavParamType::MAV_PARAM_TYPE_INT8),
    ("FENCE_ACTION", 1.0, MavParamType::MAV_PARAM_TYPE_INT8),
    ("FENCE_MARGIN", 2.0, MavParamType::MAV_PARAM_TYPE_REAL32),
];

/// `FENCE_TYPE`'s polygon bit.
pub const FENCE_TYPE_POLYGON: i64 = 4;

/// The most fence items it takes (`AC_PolyFence_loader::max_items`: at most 255).
pub const FENCE_MAX_ITEMS: u16 = 255;

/// A request unanswered this long is sent again [s] (`MissionItemProtocol::update`).
pub const REQUEST_RESEND: f64 = 1.0;

/// An upload with no item for this long is given up [s] (`upload_timeout_ms`).
pub const UPLOAD_TIMEOUT: f64 = 8.0;

/// At most this many edges limit the speed at once: the nearest.
pub const AVOID_EDGES: usize = 8;

/// What the mission protocol did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct MissionCounters {
    /// Uploads accepted (any type).
    pub accepted: u64,
    /// Uploads or items refused (any MISSION_ACK but ACCEPTED).
    pub refused: u64,
    /// Uploads given up for want of items.
    pub timed_out: u64,
    /// Times the fence was breached and FENCE_ACTION acted.
    pub breaches: u64,
}

/// An upload being received.
#[derive(Debug, Clone)]
struct Receiving {
    from: Peer,
    count: u16,
    next: u16,
    items: Vec<MISSION_ITEM_INT_DATA>,
    last_item: f64,
    last_request: f64,
}

/// The three mission types it stores, by index.
const TYPES: [MavMissionType; 3] = [
    MavMissionType::MAV_MISSION_TYPE_MISSION,
    MavMissionType::MAV_MISSION_TYPE_FENCE,
    MavMissionType::MAV_MISSION_TYPE_RALLY,
];

fn type_index(t: MavMissionType) -> Option<usize> {
    TYPES.iter().position(|x| *x == t)
}

/// The edges near the rover that limit its speed at one step: for each, the unit direction
/// from the rover to the edge's closest point and how far that point is beyond the margin
/// [m] (0 within it).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AvoidLimits {
    edges: [([f64; 2], f64); AVOID_EDGES],
    len: usize,
}

impl AvoidLimits {
    /// The limits taken.
    pub fn edges(&self) -> &[([f64; 2], f64)] {
        &self.edges[..self.len]
    }

    /// `AC_Avoid::adjust_speed` with kP 0: `speed` [m/s] along `heading` [rad] as a velocity,
    /// its component towards each edge cut to `sqrt(2 accel d)` (`limit_velocity_2D`,
    /// `get_max_speed`), `d` the distance left to the margin; the speed is then that velocity's
    /// length, with the sign it had.
    pub fn adjust_speed(&self, heading: f64, speed: f64, accel: f64) -> f64 {
        if !speed.is_finite() || self.len == 0 {
            return speed;
        }
        let mut v = [heading.cos() * speed, heading.sin() * speed];
        for (dir, d) in self.edges() {
            let max = (2.0 * accel.max(0.0) * d).sqrt();
            let toward = v[0] * dir[0] + v[1] * dir[1];
            if toward > max {
                v[0] += dir[0] * (max - toward);
                v[1] += dir[1] * (max - toward);
            }
        }
        speed.signum() * v[0].hypot(v[1])
    }
}

/// True when `p` is inside `polygon` (crossing number).
pub fn inside(polygon: &[[f64; 2]], p: [f64; 2]) -> bool {
    let mut c = false;
    let n = polygon.len();
    for i in 0..n {
        let (a, b) = (polygon[i], polygon[(i + 1) % n]);
        if (a[1] > p[1]) != (b[1] > p[1]) {
            let x = a[0] + (p[1] - a[1]) / (b[1] - a[1]) * (b[0] - a[0]);
            if p[0] < x {
                c = !c;
            }
        }
    }
    c
}

/// The closest point of segment `a`-`b` to `p`.
fn closest(a: [f64; 2], b: [f64; 2], p: [f64; 2]) -> [f64; 2] {
    let ab = [b[0] - a[0], b[1] - a[1]];
    let len2 = ab[0] * ab[0] + ab[1] * ab[1];
    let t = if len2 > 0.0 {
        (((p[0] - a[0]) * ab[0] + (p[1] - a[1]) * ab[1]) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    [a[0] + t * ab[0], a[1] + t * ab[1]]
}

/// The profile's fence: its parameters, what was uploaded, the upload in progress.
#[derive(Debug, Clone)]
pub struct StockFence {
    /// Values of [`ARDUPILOT_FENCE_PARAMS`], in order.
    pub params: [f64; 4],
    receiving: [Option<Receiving>; 3],
    /// Items stored, by type (MISSION, FENCE, RALLY).
    stored: [Vec<MISSION_ITEM_INT_DATA>; 3],
    /// The stored inclusion polygons in the local frame (x north, y east, about home).
    polygons: Vec<Vec<[f64; 2]>>,
    /// Breached (FENCE_ACTION acted) and not yet back inside.
    breached: bool,
    out: Vec<MavMessage>,
    texts: Vec<(MavSeverity, String)>,
    /// Counters.
    pub counters: MissionCounters,
}

impl Default for StockFence {
    fn default() -> Self {
        Self::new()
    }
}

impl StockFence {
    /// No fence stored, parameters at their defaults.
    pub fn new() -> Self {
        Self {
            params: ARDUPILOT_FENCE_PARAMS.map(|(_, v, _)| v),
            receiving: [None, None, None],
            stored: [Vec::new(), Vec::new(), Vec::new()],
            polygons: Vec::new(),
            breached: false,
            out: Vec::new(),
            texts: Vec::new(),
            counters: MissionCounters::default(),
        }
    }

    /// The stored items of mission type `t` (MISSION, FENCE, RALLY).
    pub fn stored(&self, t: MavMissionType) -> &[MISSION_ITEM_INT_DATA] {
        type_index(t).map_or(&[], |i| &self.stored[i])
    }

    /// The stored inclusion polygons, local (x north, y east about home) [m].
    pub fn polygons(&self) -> &[Vec<[f64; 2]>] {
        &self.polygons
    }

    /// `FENCE_MARGIN` [m].
    pub fn margin(&self) -> f64 {
        self.params[3]
    }

    /// `FENCE_ACTION`.
    pub fn action(&self) -> i64 {
        self.params[2] as i64
    }

    /// True when the polygon fence is on: `FENCE_ENABLE`, the polygon bit of `FENCE_TYPE` and
    /// a polygon stored.
    pub fn active(&self) -> bool {
        self.params[0] != 0.0
            && (self.params[1] as i64) & FENCE_TYPE_POLYGON != 0
            && !self.polygons.is_empty()
    }

    fn ack(&mut self, to: Peer, t: MavMissionType, result: MavMissionResult) {
        if result == MavMissionResult::MAV_MISSION_ACCEPTED {
            self.counters.accepted += 1;
        } else {
            self.counters.refused += 1;
        }
        self.out.push(MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: to.system,
            target_component: to.component,
            mavtype: result,
            mission_type: t,
            opaque_id: 0,
        }));
    }

    fn request(&mut self, i: usize, now: f64) {
        let Some(r) = &mut self.receiving[i] else {
            return;
        };
        r.last_request = now;
        let (from, seq) = (r.from, r.next);
        self.out
            .push(MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq,
                target_system: from.system,
                target_component: from.component,
                mission_type: TYPES[i],
            }));
    }

    /// A MISSION_COUNT or MISSION_ITEM_INT from `from` at `now` (already checked to be for
    /// this vehicle); `home` places the fence's vertices. What to send back comes from
    /// [`StockFence::take_out`].
    pub fn on_message(&mut self, now: f64, from: Peer, msg: &MavMessage, home: &Home) {
        match msg {
            MavMessage::MISSION_COUNT(c) => {
                let Some(i) = type_index(c.mission_type) else {
                    return self.ack(
                        from,
                        c.mission_type,
                        MavMissionResult::MAV_MISSION_UNSUPPORTED,
                    );
                };
                if let Some(r) = &self.receiving[i] {
                    if r.from != from {
                        return self.ack(
                            from,
                            c.mission_type,
                            MavMissionResult::MAV_MISSION_DENIED,
                        );
                    }
                }
                self.receiving[i] = None;
                if c.count > FENCE_MAX_ITEMS {
                    self.texts.push((
                        MavSeverity::MAV_SEVERITY_WARNING,
                        format!("Only {FENCE_MAX_ITEMS} items are supported"),
                    ));
                    return self.ack(from, c.mission_type, MavMissionResult::MAV_MISSION_NO_SPACE);
                }
                self.receiving[i] = Some(Receiving {
                    from,
                    count: c.count,
                    next: 0,
                    items: Vec::with_capacity(usize::from(c.count)),
                    last_item: now,
                    last_request: now,
                });
                if c.count == 0 {
                    self.complete(i, from, home);
                } else {
                    self.request(i, now);
                }
            }
            MavMessage::MISSION_ITEM_INT(item) => {
                let t = item.mission_type;
                let Some(i) = type_index(t) else {
                    return self.ack(from, t, MavMissionResult::MAV_MISSION_UNSUPPORTED);
                };
                let Some(r) = &mut self.receiving[i] else {
                    return self.ack(from, t, MavMissionResult::MAV_MISSION_ERROR);
                };
                if item.seq != r.next {
                    return self.ack(from, t, MavMissionResult::MAV_MISSION_INVALID_SEQUENCE);
                }
                if r.from != from {
                    return self.ack(from, t, MavMissionResult::MAV_MISSION_DENIED);
                }
                if t == MavMissionType::MAV_MISSION_TYPE_FENCE {
                    if let Err(e) = check_fence_item(item) {
                        self.receiving[i] = None;
                        return self.ack(from, t, e);
                    }
                }
                r.items.push(item.clone());
                r.next += 1;
                r.last_item = now;
                if r.next >= r.count {
                    self.complete(i, from, home);
                } else {
                    self.request(i, now);
                }
            }
            _ => {}
        }
    }

    /// The end of an upload: the fence checked and stored, the ACK.
    fn complete(&mut self, i: usize, from: Peer, home: &Home) {
        let Some(r) = self.receiving[i].take() else {
            return;
        };
        if TYPES[i] == MavMissionType::MAV_MISSION_TYPE_FENCE {
            match fence_polygons(&r.items) {
                Some(polygons) => {
                    self.polygons = polygons
                        .iter()
                        .map(|p| {
                            p.iter()
                                .map(|&(lat, lon)| {
                                    let (n, e) = local_of(
                                        home,
                                        f64::from(lat) * 1e-7,
                                        f64::from(lon) * 1e-7,
                                    );
                                    [n, e]
                                })
                                .collect()
                        })
                        .collect();
                    self.breached = false;
                }
                None => return self.ack(from, TYPES[i], MavMissionResult::MAV_MISSION_ERROR),
            }
        }
        self.stored[i] = r.items;
        self.ack(from, TYPES[i], MavMissionResult::MAV_MISSION_ACCEPTED);
    }

    /// Requests sent again, uploads given up, at `now`.
    pub fn poll(&mut self, now: f64) {
        for (i, t) in TYPES.into_iter().enumerate() {
            let Some(r) = &self.receiving[i] else {
                continue;
            };
            if now - r.last_item > UPLOAD_TIMEOUT {
                let from = r.from;
                self.receiving[i] = None;
                self.counters.timed_out += 1;
                if t == MavMissionType::MAV_MISSION_TYPE_FENCE {
                    self.texts.push((
                        MavSeverity::MAV_SEVERITY_WARNING,
                        "Fence upload timeout".into(),
                    ));
                }
                self.ack(from, t, MavMissionResult::MAV_MISSION_OPERATION_CANCELLED);
            } else if now - r.last_request > REQUEST_RESEND {
                self.request(i, now);
            }
        }
    }

    /// Messages to send (requests, acknowledgements).
    pub fn take_out(&mut self) -> Vec<MavMessage> {
        std::mem::take(&mut self.out)
    }

    /// STATUSTEXTs to send.
    pub fn take_texts(&mut self) -> Vec<(MavSeverity, String)> {
        std::mem::take(&mut self.texts)
    }

    /// The fence check of an armed rover at `p` (local): true once when it is outside every
    /// stored polygon, the fence on and `FENCE_ACTION` not 0 (report only): the profile then
    /// puts it in HOLD (the action Hold; RTL and the rest, which the profile does not fly,
    /// hold too). Back inside, a later breach acts again.
    pub fn breach(&mut self, p: [f64; 2]) -> bool {
        if !self.active() {
            self.breached = false;
            return false;
        }
        let outside = !self.polygons.iter().any(|poly| inside(poly, p));
        if !outside {
            self.breached = false;
            return false;
        }
        if self.breached {
            return false;
        }
        self.breached = true;
        self.counters.breaches += 1;
        self.action() != 0
    }

    /// The edges that limit its speed at `p` (local) with the fence on and `p` inside a
    /// polygon (outside, nothing is limited, as AC_Avoid leaves a breached fence to the
    /// breach action): each edge of the polygons it is in, the [`AVOID_EDGES`] nearest.
    pub fn limits(&self, p: [f64; 2]) -> Option<AvoidLimits> {
        if !self.active() {
            return None;
        }
        let margin = self.margin().max(0.0);
        let mut all: Vec<([f64; 2], f64)> = Vec::new();
        for poly in self.polygons.iter().filter(|poly| inside(poly, p)) {
            for k in 0..poly.len() {
                let c = closest(poly[k], poly[(k + 1) % poly.len()], p);
                let d = [c[0] - p[0], c[1] - p[1]];
                let dist = d[0].hypot(d[1]);
                if dist > 0.0 {
                    all.push(([d[0] / dist, d[1] / dist], (dist - margin).max(0.0)));
                }
            }
        }
        if all.is_empty() {
            return None;
        }
        all.sort_by(|a, b| a.1.total_cmp(&b.1));
        let mut limits = AvoidLimits::default();
        for (slot, e) in limits.edges.iter_mut().zip(&all) {
            *slot = *e;
        }
        limits.len = all.len().min(AVOID_EDGES);
        Some(limits)
    }
}

/// One FENCE item as `convert_MISSION_ITEM_INT_to_AC_PolyFenceItem` takes it (the `_INT`
/// frames, deprecated in the dialect, still taken as the firmware takes them).
#[allow(deprecated)]
fn check_fence_item(item: &MISSION_ITEM_INT_DATA) -> Result<(), MavMissionResult> {
    use MavFrame as F;
    if !matches!(
        item.frame,
        F::MAV_FRAME_GLOBAL
            | F::MAV_FRAME_GLOBAL_INT
            | F::MAV_FRAME_GLOBAL_RELATIVE_ALT
            | F::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
            | F::MAV_FRAME_GLOBAL_TERRAIN_ALT
            | F::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT
    ) {
        return Err(MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME);
    }
    if !item.param1.is_finite() {
        return Err(MavMissionResult::MAV_MISSION_INVALID_PARAM1);
    }
    match item.command {
        MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION => {
            if !(0.0..=255.0).contains(&item.param1) {
                return Err(MavMissionResult::MAV_MISSION_INVALID_PARAM1);
            }
            Ok(())
        }
        MavCmd::MAV_CMD_NAV_FENCE_RETURN_POINT => Ok(()),
        _ => Err(MavMissionResult::MAV_MISSION_UNSUPPORTED),
    }
}

/// The inclusion polygons of a FENCE upload, (lat, lon) in 1e-7 degrees, checked as
/// `AC_PolyFence_loader` checks a fence before it writes it: each polygon's vertices in a
/// run, each carrying the run's length, at least 3; None if not.
fn fence_polygons(items: &[MISSION_ITEM_INT_DATA]) -> Option<Vec<Vec<(i32, i32)>>> {
    let mut out = Vec::new();
    let mut k = 0;
    while k < items.len() {
        let item = &items[k];
        if item.command == MavCmd::MAV_CMD_NAV_FENCE_RETURN_POINT {
            k += 1;
            continue;
        }
        let n = item.param1 as usize;
        if n < 3 || k + n > items.len() {
            return None;
        }
        let run = &items[k..k + n];
        if run.iter().any(|v| {
            v.command != MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
                || v.param1 as usize != n
        }) {
            return None;
        }
        out.push(run.iter().map(|v| (v.x, v.y)).collect());
        k += n;
    }
    Some(out)
}

#[cfg(test)]
mod tests;
