//! Mission files as the ground-control tools save them, read into the waypoints of the
//! leader's path: a QGroundControl `.plan` (JSON) or a `QGC WPL 110` `.waypoints` file (what
//! Mission Planner and MAVProxy's `wp save` write).
//!
//! What is taken from a mission, item by item:
//! - `MAV_CMD_NAV_WAYPOINT` (16) in a global frame (0 `GLOBAL`, 3 `GLOBAL_RELATIVE_ALT`,
//!   5 `GLOBAL_INT`, 6 `GLOBAL_RELATIVE_ALT_INT`, 10 `GLOBAL_TERRAIN_ALT`, 11
//!   `GLOBAL_TERRAIN_ALT_INT`): a waypoint, its latitude and longitude mapped about the
//!   scenario's `home` into the local frame (x north, y east); its altitude is kept for the
//!   upload and otherwise unused (a rover drives on the ground). The hold time, acceptance
//!   radius and the other parameters are not followed: the path runs through each point at
//!   the scenario's speed.
//! - `DO_*` commands (176 to 252) other than `DO_JUMP`: ignored (camera, servo, speed changes;
//!   the speed is the scenario's).
//! - Anything else (`DO_JUMP` 177, takeoff, land, loiter, return to launch, conditions, a
//!   survey or any other complex item of a `.plan`): refused, naming the item, because the
//!   path would not be what the mission says.
//!
//! Item 0 of a `.waypoints` file is the home position that the tools write first; it is read
//! and checked but not a waypoint (a `.plan` keeps it as `plannedHomePosition`). A mission
//! needs at least one waypoint, at most [`MAX_ITEMS`] items, and every waypoint within
//! 10 km of `home` (the local frame's range).

use proto::rover::Home;
use serde_json::Value;
use std::path::{Path, PathBuf};
use vehicle_sim::bounds;

/// `MAV_CMD_NAV_WAYPOINT`.
pub const NAV_WAYPOINT: u16 = 16;
/// `MAV_CMD_DO_JUMP`: refused (the path would loop).
pub const DO_JUMP: u16 = 177;
/// The `DO_*` commands' range, ignored except [`DO_JUMP`].
pub const DO_COMMANDS: std::ops::RangeInclusive<u16> = 176..=252;
/// The global frames a waypoint may be given in.
pub const GLOBAL_FRAMES: [u8; 6] = [0, 3, 5, 6, 10, 11];
/// Most items a mission file may hold.
pub const MAX_ITEMS: usize = 1000;

/// One waypoint of a mission.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Waypoint {
    /// Latitude [deg] (WGS84).
    pub lat: f64,
    /// Longitude [deg].
    pub lon: f64,
    /// Altitude [m] in `frame`'s sense, as the file gives it.
    pub alt: f64,
    /// Its MAV_FRAME.
    pub frame: u8,
    /// North, east of the scenario's home [m].
    pub local: [f64; 2],
}

/// A mission read from a file: its waypoints in order.
#[derive(Debug, Clone, PartialEq)]
pub struct Mission {
    /// The file it was read from.
    pub path: PathBuf,
    /// The waypoints (at least one).
    pub waypoints: Vec<Waypoint>,
    /// Items ignored (`DO_*`).
    pub ignored: usize,
}

impl Mission {
    /// The waypoints in the local frame [m].
    pub fn local_points(&self) -> Vec<[f64; 2]> {
        self.waypoints.iter().map(|w| w.local).collect()
    }
}

/// Why a mission file was refused: where in it (`line 4, lat` or `mission.items[2].command`)
/// and what is allowed.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanError {
    /// Where in the file.
    pub at: String,
    /// What is wrong and what would be valid.
    pub message: String,
}

fn err(at: impl Into<String>, message: impl Into<String>) -> PlanError {
    PlanError {
        at: at.into(),
        message: message.into(),
    }
}

/// The file kinds, by their first bytes: JSON (`.plan`) or `QGC WPL` text.
pub fn parse(text: &str, path: &Path, home: &Home) -> Result<Mission, PlanError> {
    let first = text.trim_start();
    let raw = if first.starts_with('{') {
        parse_plan(text)?
    } else if first.starts_with("QGC WPL") {
        parse_wpl(text)?
    } else {
        return Err(err(
            "line 1",
            "not a mission file: a QGroundControl .plan (JSON, `{ \"fileType\": \"Plan\", ... }`) \
             or a waypoints file whose first line is `QGC WPL 110`",
        ));
    };
    let mut waypoints = Vec::new();
    let mut ignored = 0;
    for item in raw {
        match item.command {
            NAV_WAYPOINT => {
                if !GLOBAL_FRAMES.contains(&item.frame) {
                    return Err(err(
                        format!("{}frame", item.at),
                        format!(
                            "a waypoint's frame must be a global one ({GLOBAL_FRAMES:?}: \
                             GLOBAL, GLOBAL_RELATIVE_ALT and their _INT and TERRAIN_ALT forms), \
                             got {}",
                            item.frame
                        ),
                    ));
                }
                let (lat, lon, alt) = item.position;
                if !(lat.is_finite() && (-90.0..=90.0).contains(&lat)) {
                    return Err(err(
                        format!("{}{}", item.at, item.names[0]),
                        format!("latitude must be in [-90, 90] degrees, got {lat}"),
                    ));
                }
                if !(lon.is_finite() && (-180.0..=180.0).contains(&lon)) {
                    return Err(err(
                        format!("{}{}", item.at, item.names[1]),
                        format!("longitude must be in [-180, 180] degrees, got {lon}"),
                    ));
                }
                let (x, y) = home.to_local(lat, lon);
                if bounds::POSITION.check(x).is_err() || bounds::POSITION.check(y).is_err() {
                    return Err(err(
                        item.at.trim_end_matches([',', ' ', '.']).to_string(),
                        format!(
                            "the waypoint ({lat}, {lon}) is {:.1} km from home ({}, {}): \
                             waypoints must lie within 10 km of it (north and east in \
                             [-1e4, 1e4] m)",
                            x.hypot(y) / 1e3,
                            home.lat(),
                            home.lon()
                        ),
                    ));
                }
                waypoints.push(Waypoint {
                    lat,
                    lon,
                    alt: if alt.is_finite() { alt } else { 0.0 },
                    frame: item.frame,
                    local: [x, y],
                });
            }
            c if DO_COMMANDS.contains(&c) && c != DO_JUMP => ignored += 1,
            c => {
                return Err(err(
                    format!("{}command", item.at),
                    format!(
                        "command {c} is not taken: a mission for the leader holds \
                         MAV_CMD_NAV_WAYPOINT (16) items, and DO_* items (176-252, not DO_JUMP \
                         177), which are ignored"
                    ),
                ))
            }
        }
    }
    if waypoints.is_empty() {
        return Err(err(
            "mission",
            "has no waypoint (MAV_CMD_NAV_WAYPOINT, 16): the leader's path needs at least one",
        ));
    }
    Ok(Mission {
        path: path.to_path_buf(),
        waypoints,
        ignored,
    })
}

/// One item as read, before it is taken or refused.
struct RawItem {
    /// Where it is in the file, as a prefix for a field: `line 4, ` or `mission.items[2].`.
    at: String,
    /// The names of its latitude and longitude fields.
    names: [&'static str; 2],
    command: u16,
    frame: u8,
    /// Latitude, longitude, altitude (NaN where a `.plan` has null).
    position: (f64, f64, f64),
}

/// A `QGC WPL 110` file: a header line, then one item a line, tab- (or space-) separated
/// `seq current frame command p1 p2 p3 p4 lat lon alt autocontinue`, item 0 the home.
fn parse_wpl(text: &str) -> Result<Vec<RawItem>, PlanError> {
    let mut lines = text.lines().enumerate();
    let (_, header) = lines.next().expect("starts with QGC WPL");
    let version = header.trim().trim_start_matches("QGC WPL").trim();
    if version != "110" {
        return Err(err(
            "line 1",
            format!(
                "the waypoints format must be `QGC WPL 110`, got `{}`",
                header.trim()
            ),
        ));
    }
    const COLUMNS: [&str; 12] = [
        "seq",
        "current",
        "frame",
        "command",
        "param1",
        "param2",
        "param3",
        "param4",
        "lat",
        "lon",
        "alt",
        "autocontinue",
    ];
    let mut items = Vec::new();
    let mut expected_seq = 0u64;
    for (i, line) in lines {
        let n = i + 1;
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.len() != COLUMNS.len() {
            return Err(err(
                format!("line {n}"),
                format!(
                    "needs {} columns ({}), got {}",
                    COLUMNS.len(),
                    COLUMNS.join(" "),
                    fields.len()
                ),
            ));
        }
        let int = |c: usize, max: u64| -> Result<u64, PlanError> {
            fields[c]
                .parse::<u64>()
                .ok()
                .filter(|v| *v <= max)
                .ok_or_else(|| {
                    err(
                        format!("line {n}, {}", COLUMNS[c]),
                        format!("must be a whole number in 0..={max}, got `{}`", fields[c]),
                    )
                })
        };
        let num = |c: usize| -> Result<f64, PlanError> {
            fields[c].parse::<f64>().map_err(|_| {
                err(
                    format!("line {n}, {}", COLUMNS[c]),
                    format!("must be a number, got `{}`", fields[c]),
                )
            })
        };
        let seq = int(0, u64::from(u16::MAX))?;
        if seq != expected_seq {
            return Err(err(
                format!("line {n}, seq"),
                format!("items must be numbered 0, 1, 2, ... in order: expected {expected_seq}, got {seq}"),
            ));
        }
        expected_seq += 1;
        int(1, 1)?;
        let frame = int(2, 255)? as u8;
        let command = int(3, u64::from(u16::MAX))? as u16;
        for c in 4..=7 {
            num(c)?;
        }
        let position = (num(8)?, num(9)?, num(10)?);
        int(11, 1)?;
        if seq as usize > MAX_ITEMS {
            return Err(err(
                format!("line {n}"),
                format!("a mission holds at most {MAX_ITEMS} items"),
            ));
        }
        if seq == 0 {
            // The home the tool wrote: checked, not a waypoint.
            let (lat, lon, _) = position;
            if !((-90.0..=90.0).contains(&lat) && (-180.0..=180.0).contains(&lon)) {
                return Err(err(
                    format!("line {n}, lat"),
                    format!(
                        "item 0 (home) must be a latitude in [-90, 90] and a longitude in \
                         [-180, 180], got ({lat}, {lon})"
                    ),
                ));
            }
            continue;
        }
        items.push(RawItem {
            at: format!("line {n}, "),
            names: ["lat", "lon"],
            command,
            frame,
            position,
        });
    }
    if expected_seq == 0 {
        return Err(err(
            "line 2",
            "no items: item 0 (home) and at least one waypoint are needed",
        ));
    }
    Ok(items)
}

/// A QGroundControl `.plan`: `{"fileType": "Plan", "mission": {"items": [...],
/// "plannedHomePosition": [lat, lon, alt]}, ...}`, each item a `SimpleItem` with `command`,
/// `frame` and `params` (7 numbers or null: param1-4, lat, lon, alt).
fn parse_plan(text: &str) -> Result<Vec<RawItem>, PlanError> {
    let doc: Value = serde_json::from_str(text)
        .map_err(|e| err(format!("line {}", e.line()), format!("not valid JSON: {e}")))?;
    if doc.get("fileType").and_then(Value::as_str) != Some("Plan") {
        return Err(err(
            "fileType",
            "must be \"Plan\" (a QGroundControl plan file)",
        ));
    }
    let mission = doc
        .get("mission")
        .and_then(Value::as_object)
        .ok_or_else(|| {
            err(
                "mission",
                "missing: a plan's mission is an object with `items`",
            )
        })?;
    if let Some(home) = mission.get("plannedHomePosition") {
        let ok = home.as_array().is_some_and(|a| {
            a.len() == 3
                && a.iter().all(|v| v.is_number())
                && (-90.0..=90.0).contains(&a[0].as_f64().unwrap_or(f64::NAN))
                && (-180.0..=180.0).contains(&a[1].as_f64().unwrap_or(f64::NAN))
        });
        if !ok {
            return Err(err(
                "mission.plannedHomePosition",
                format!("must be [lat, lon, alt] (latitude in [-90, 90], longitude in [-180, 180]), got {home}"),
            ));
        }
    }
    let items = mission
        .get("items")
        .and_then(Value::as_array)
        .ok_or_else(|| err("mission.items", "missing: a list of mission items"))?;
    if items.len() > MAX_ITEMS {
        return Err(err(
            "mission.items",
            format!("at most {MAX_ITEMS} items, got {}", items.len()),
        ));
    }
    let mut out = Vec::with_capacity(items.len());
    for (i, item) in items.iter().enumerate() {
        let at = format!("mission.items[{i}]");
        let kind = item.get("type").and_then(Value::as_str);
        if kind != Some("SimpleItem") {
            return Err(err(
                format!("{at}.type"),
                format!(
                    "must be \"SimpleItem\": complex items (surveys, corridor scans, ...) are \
                     not taken, got {}",
                    item.get("type")
                        .map_or("nothing".to_string(), Value::to_string)
                ),
            ));
        }
        let whole = |field: &str, max: u64| -> Result<u64, PlanError> {
            item.get(field)
                .and_then(Value::as_u64)
                .filter(|v| *v <= max)
                .ok_or_else(|| {
                    err(
                        format!("{at}.{field}"),
                        format!(
                            "must be a whole number in 0..={max}, got {}",
                            item.get(field)
                                .map_or("nothing".to_string(), Value::to_string)
                        ),
                    )
                })
        };
        let command = whole("command", u64::from(u16::MAX))? as u16;
        let frame = whole("frame", 255)? as u8;
        let params = item
            .get("params")
            .and_then(Value::as_array)
            .filter(|p| p.len() == 7)
            .ok_or_else(|| {
                err(
                    format!("{at}.params"),
                    "must be 7 values (param1-4, latitude, longitude, altitude; numbers or null)",
                )
            })?;
        let mut p = [f64::NAN; 7];
        for (k, v) in params.iter().enumerate() {
            p[k] = match v {
                Value::Null => f64::NAN,
                Value::Number(n) => n.as_f64().unwrap_or(f64::NAN),
                other => {
                    return Err(err(
                        format!("{at}.params[{k}]"),
                        format!("must be a number or null, got {other}"),
                    ))
                }
            };
        }
        out.push(RawItem {
            at: format!("{at}."),
            names: ["params[4]", "params[5]"],
            command,
            frame,
            position: (p[4], p[5], p[6]),
        });
    }
    Ok(out)
}

/// Reads and parses the mission file at `path`.
pub fn load(path: &Path, home: &Home) -> Result<Mission, LoadError> {
    let text = std::fs::read_to_string(path).map_err(LoadError::Read)?;
    parse(&text, path, home).map_err(LoadError::Plan)
}

/// Why [`load`] failed.
#[derive(Debug)]
pub enum LoadError {
    /// The file could not be read.
    Read(std::io::Error),
    /// It was refused.
    Plan(PlanError),
}

#[cfg(test)]
mod tests {
    use super::*;

    fn home() -> Home {
        Home::SITL
    }

    fn wpl(lines: &[&str]) -> String {
        let mut s = String::from("QGC WPL 110\n");
        for l in lines {
            s.push_str(&l.replace(' ', "\t"));
            s.push('\n');
        }
        s
    }

    const HOME_LINE: &str = "0 1 0 16 0 0 0 0 -35.363261 149.165230 584.0 1";

    #[test]
    fn a_waypoints_file_maps_about_home_and_skips_do_items() {
        let (lat, lon) = home().to_geodetic(10.0, 5.0);
        let text = wpl(&[
            HOME_LINE,
            &format!("1 0 3 16 0 0 0 0 {lat:.9} {lon:.9} 0 1"),
            "2 0 3 178 1 2.0 -1 0 0 0 0 1",
            &format!(
                "3 0 3 16 0 0 0 0 {:.9} {:.9} 0 1",
                home().lat(),
                home().lon()
            ),
        ]);
        let m = parse(&text, Path::new("m.waypoints"), &home()).unwrap();
        assert_eq!(m.waypoints.len(), 2);
        assert_eq!(m.ignored, 1);
        let p = m.local_points();
        assert!(
            (p[0][0] - 10.0).abs() < 1e-3 && (p[0][1] - 5.0).abs() < 1e-3,
            "{p:?}"
        );
        assert!(p[1][0].abs() < 1e-3 && p[1][1].abs() < 1e-3, "{p:?}");
    }

    #[test]
    fn a_plan_maps_about_home() {
        let (lat, lon) = home().to_geodetic(-3.0, 4.0);
        let text = format!(
            r#"{{"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
              "mission": {{"version": 2, "plannedHomePosition": [-35.363261, 149.16523, 584],
                "items": [
                  {{"type": "SimpleItem", "command": 16, "frame": 3, "autoContinue": true,
                    "doJumpId": 1, "params": [0, 0, 0, null, {lat}, {lon}, 0]}},
                  {{"type": "SimpleItem", "command": 206, "frame": 2, "autoContinue": true,
                    "doJumpId": 2, "params": [0, 0, 0, 0, 0, 0, 0]}}
                ]}},
              "geoFence": {{"circles": [], "polygons": [], "version": 2}},
              "rallyPoints": {{"points": [], "version": 2}}}}"#
        );
        let m = parse(&text, Path::new("m.plan"), &home()).unwrap();
        assert_eq!((m.waypoints.len(), m.ignored), (1, 1));
        let p = m.waypoints[0].local;
        assert!(
            (p[0] + 3.0).abs() < 1e-3 && (p[1] - 4.0).abs() < 1e-3,
            "{p:?}"
        );
    }

    fn refused(text: &str) -> PlanError {
        parse(text, Path::new("x"), &home()).expect_err(text)
    }

    #[test]
    fn bad_waypoints_files_name_the_line_and_the_field() {
        for (lines, at, says) in [
            (
                vec![HOME_LINE, "1 0 3 16 0 0 0 0 -35.36 149.16 0"],
                "line 3",
                "12 columns",
            ),
            (
                vec![HOME_LINE, "2 0 3 16 0 0 0 0 -35.36 149.16 0 1"],
                "line 3, seq",
                "expected 1",
            ),
            (
                vec![HOME_LINE, "1 0 3 16 0 0 0 0 north 149.16 0 1"],
                "line 3, lat",
                "a number",
            ),
            (
                vec![HOME_LINE, "1 0 3 16 0 0 0 0 -95 149.16 0 1"],
                "line 3, lat",
                "[-90, 90]",
            ),
            (
                vec![HOME_LINE, "1 0 3 16 0 0 0 0 -35.36 190 0 1"],
                "line 3, lon",
                "[-180, 180]",
            ),
            (
                vec![HOME_LINE, "1 0 3 16 0 0 0 0 -35.0 149.16 0 1"],
                "line 3",
                "within 10 km",
            ),
            (
                vec![HOME_LINE, "1 0 1 16 0 0 0 0 1 2 0 1"],
                "line 3, frame",
                "global",
            ),
            (
                vec![HOME_LINE, "1 0 3 21 0 0 0 0 -35.36 149.16 0 1"],
                "line 3, command",
                "command 21",
            ),
            (
                vec![HOME_LINE, "1 0 3 177 1 3 0 0 0 0 0 1"],
                "line 3, command",
                "not DO_JUMP",
            ),
            (
                vec![HOME_LINE, "1 0 3 178 1 2 -1 0 0 0 0 1"],
                "mission",
                "no waypoint",
            ),
            (
                vec![HOME_LINE, "1 2 3 16 0 0 0 0 -35.36 149.16 0 1"],
                "line 3, current",
                "0..=1",
            ),
            (vec![], "line 2", "no items"),
        ] {
            let e = refused(&wpl(&lines));
            assert!(e.at == at && e.message.contains(says), "{lines:?}: {e:?}");
        }
        let e = refused("QGC WPL 120\n");
        assert!(
            e.at == "line 1" && e.message.contains("QGC WPL 110"),
            "{e:?}"
        );
        let e = refused("name,lat,lon\n");
        assert!(e.at == "line 1" && e.message.contains(".plan"), "{e:?}");
    }

    #[test]
    fn bad_plans_name_the_json_path() {
        let item = |body: &str| {
            format!(
                r#"{{"fileType": "Plan", "mission": {{"items": [
                  {{"type": "SimpleItem", "command": 16, "frame": 3,
                    "params": [0, 0, 0, 0, -35.3632, 149.1652, 0]}}, {body}]}}}}"#
            )
        };
        for (text, at, says) in [
            (
                item(r#"{"type": "ComplexItem", "complexItemType": "survey"}"#),
                "mission.items[1].type",
                "complex items",
            ),
            (
                item(
                    r#"{"type": "SimpleItem", "command": 22, "frame": 3, "params": [0,0,0,0,0,0,10]}"#,
                ),
                "mission.items[1].command",
                "command 22",
            ),
            (
                item(
                    r#"{"type": "SimpleItem", "command": 16, "frame": 3, "params": [0,0,0,0,0,0]}"#,
                ),
                "mission.items[1].params",
                "7 values",
            ),
            (
                item(
                    r#"{"type": "SimpleItem", "command": 16, "frame": 3, "params": [0,0,0,0,"a",0,0]}"#,
                ),
                "mission.items[1].params[4]",
                "number or null",
            ),
            (
                item(
                    r#"{"type": "SimpleItem", "command": 16, "frame": 3, "params": [0,0,0,0,null,149.1,0]}"#,
                ),
                "mission.items[1].params[4]",
                "latitude",
            ),
            (
                item(
                    r#"{"type": "SimpleItem", "command": -1, "frame": 3, "params": [0,0,0,0,0,0,0]}"#,
                ),
                "mission.items[1].command",
                "whole number",
            ),
            (
                r#"{"fileType": "Fence"}"#.to_string(),
                "fileType",
                "\"Plan\"",
            ),
            (
                r#"{"fileType": "Plan", "mission": {}}"#.to_string(),
                "mission.items",
                "missing",
            ),
            (
                r#"{"fileType": "Plan", "mission": {"items": [], "plannedHomePosition": [1, 2]}}"#
                    .to_string(),
                "mission.plannedHomePosition",
                "[lat, lon, alt]",
            ),
            (
                "{\"fileType\": \"Plan\",\n \"mission\": {\"items\": [}".to_string(),
                "line 2",
                "not valid JSON",
            ),
        ] {
            let e = refused(&text);
            assert!(e.at == at && e.message.contains(says), "{text}: {e:?}");
        }
    }
}
