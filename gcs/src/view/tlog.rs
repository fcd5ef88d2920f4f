//! `gcs view FILE.tlog`: a telemetry log of any tool (MAVProxy, QGroundControl, pymavlink, a
//! SITL's, ours) read back for the page. A tlog is, repeated, an 8-byte big-endian UNIX time in
//! microseconds and one MAVLink 1 or 2 frame.
//!
//! Every vehicle (by system id) gets its track on the local frame (x north, y east) about one
//! home, its modes and arming over time, and, with the scenario, the formation error of each
//! follower. What counts as a vehicle is decided from its HEARTBEAT: a MAV_TYPE that is a
//! vehicle and an autopilot that is not MAV_AUTOPILOT_INVALID; ground stations, companions,
//! gimbals, cameras and the like are not. Records that do not parse are counted and skipped:
//! the reader looks for the next offset where a timestamp and a valid frame (known message,
//! good checksum) start again. Frames of messages outside the common dialect are counted and
//! stepped over by their own length.

use super::replay::{read_regular_bytes, VehicleRow, MAX_SAMPLES, REPLAY_RATE};
use super::RunInfo;
use anyhow::{bail, Context};
use proto::autopilot::{ardupilot_rover, px4};
use proto::frame::{FrameError, RawFrame, IFLAG_SIGNED, SIGNATURE_LEN, STX_V1, STX_V2};
use proto::rover::Home;
use proto::MavMessage;
use serde::Serialize;
use station::config::Scenario;
use std::collections::BTreeMap;
use std::path::Path;

/// A position older than this is not drawn [s]: the track has a gap.
pub const STALE: f64 = 3.0;

/// What the reader met, record by record.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq, Eq)]
pub struct FrameCounts {
    /// Records read whose frame is valid (known message, good checksum).
    pub frames: u64,
    /// Valid frames whose payload did not decode (an enum value out of range).
    pub undecoded: u64,
    /// Records of messages outside the common dialect (stepped over by their length).
    pub unknown: u64,
    /// Records that did not parse (no start marker, bad checksum, an implausible time):
    /// skipped up to the next record that does.
    pub bad: u64,
    /// Bytes skipped with them.
    pub bad_bytes: u64,
    /// The file ends inside a record (a writer that died mid-frame).
    pub truncated: bool,
}

/// One change of a vehicle's mode or arming.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ModeChange {
    /// Time since the log's first record [s].
    pub t: f64,
    /// The mode as its autopilot's tools name it.
    pub mode: String,
    /// HEARTBEAT base_mode has SAFETY_ARMED.
    pub armed: bool,
}

/// One vehicle's track: the page's column layout (positions may be missing: `null`).
#[derive(Debug, Clone, Serialize, Default)]
pub struct Track {
    /// Position (x north, y east) [m], per sample.
    pub pos: Vec<Option<[f64; 2]>>,
    /// Never known in a log (the station's tracked target): all `null`.
    pub target: Vec<Option<[f64; 2]>>,
    /// Its slot, leader plus L_i(t), with the scenario [m].
    pub slot: Option<Vec<Option<[f64; 2]>>>,
    /// Formation error |p_i - p_o - L_i(t)| with the scenario [m].
    pub err: Vec<Option<f64>>,
    /// RMS of the formation error over the metrics' window [m].
    pub rms: Option<f64>,
    /// Samples in that RMS.
    pub samples: u64,
}

/// The log as one run of the page.
#[derive(Debug, Clone, Serialize, Default)]
pub struct TlogRun {
    /// `tlog`.
    pub predictor: String,
    /// None: a log has no summary.json.
    pub summary: Option<()>,
    /// Sample times: since the log's first record, or scenario time with the scenario [s].
    pub t: Vec<f64>,
    /// The first vehicle (the scenario's leader with the scenario).
    pub leader: Vec<Option<[f64; 2]>>,
    /// Never in a log: all `null`.
    pub arrived: Vec<Option<[f64; 2]>>,
    /// Never in a log: all `null`.
    pub prediction_error: Vec<Option<f64>>,
    /// `|eps(t)|`, the followers' errors stacked, with the scenario [m].
    pub formation_error: Vec<Option<f64>>,
    /// The other vehicles.
    pub followers: Vec<Track>,
    /// Pooled RMS formation error over the metrics' window [m].
    pub formation_rms: Option<f64>,
    /// The file's name.
    pub file: String,
}

/// Everything the page replays of a log.
#[derive(Debug, Clone, Serialize, Default)]
pub struct TlogReplay {
    /// One run.
    pub runs: Vec<TlogRun>,
    /// The table, in the runs' order (the leader's row first).
    pub vehicles: Vec<VehicleRow>,
    /// Per row, its modes over time (empty for a scenario vehicle absent from the log).
    pub modes: Vec<Vec<ModeChange>>,
    /// What the reader met.
    pub frames: FrameCounts,
    /// Where the home came from: `scenario`, `HOME_POSITION`, `GLOBAL_POSITION_INT` or none.
    pub home_from: Option<String>,
}

/// One record the view uses, kept small (a log of a gigabyte holds millions of them).
struct Msg {
    micros: u64,
    sysid: u8,
    compid: u8,
    item: Item,
}

/// What the view takes from a message.
#[derive(Debug, Clone, Copy)]
enum Item {
    /// HEARTBEAT.
    Heartbeat {
        mavtype: u32,
        autopilot: u32,
        custom_mode: u32,
        armed: bool,
    },
    /// GLOBAL_POSITION_INT [degE7, degE7, mm].
    Global { lat: i32, lon: i32, alt: i32 },
    /// LOCAL_POSITION_NED [m].
    Local { x: f32, y: f32 },
    /// HOME_POSITION [degE7, degE7, mm].
    Home { lat: i32, lon: i32, alt: i32 },
}

impl Item {
    fn of(msg: &MavMessage) -> Option<Item> {
        Some(match msg {
            MavMessage::HEARTBEAT(h) => Item::Heartbeat {
                mavtype: h.mavtype as u32,
                autopilot: h.autopilot as u32,
                custom_mode: h.custom_mode,
                armed: h
                    .base_mode
                    .contains(proto::dialect::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
            },
            MavMessage::GLOBAL_POSITION_INT(g) => Item::Global {
                lat: g.lat,
                lon: g.lon,
                alt: g.alt,
            },
            MavMessage::LOCAL_POSITION_NED(l) => Item::Local { x: l.x, y: l.y },
            MavMessage::HOME_POSITION(h) => Item::Home {
                lat: h.latitude,
                lon: h.longitude,
                alt: h.altitude,
            },
            _ => return None,
        })
    }
}

/// Plausible record times: 2001-09 to 2128 [µs since the UNIX epoch].
const MICROS_RANGE: (u64, u64) = (1_000_000_000_000_000, 5_000_000_000_000_000);
/// A record more than this away from the previous good one is not one [µs] (a day).
const MICROS_JUMP: u64 = 86_400_000_000;

/// What is at `at` in `bytes`: the record's length and frame, or why not.
enum At {
    /// A record of a valid frame.
    Frame(usize, u64, RawFrame),
    /// A record of a frame outside the common dialect: its length and (system id, component
    /// id, sequence number) from its header.
    Unknown(usize, (u8, u8, u8)),
    /// The file ends inside the record.
    Truncated,
    /// Not a record.
    Bad,
}

fn record_at(bytes: &[u8], at: usize, last: Option<u64>, strict: bool) -> At {
    let rest = &bytes[at..];
    if rest.len() < 8 + 2 {
        return At::Truncated;
    }
    let micros = u64::from_be_bytes(rest[..8].try_into().expect("8 bytes"));
    let plausible = (MICROS_RANGE.0..MICROS_RANGE.1).contains(&micros)
        && last.is_none_or(|l| micros.abs_diff(l) <= MICROS_JUMP);
    if !plausible {
        return At::Bad;
    }
    let f = &rest[8..];
    let len = match f[0] {
        STX_V1 => 1 + 5 + f[1] as usize + 2,
        STX_V2 => {
            let Some(&flags) = f.get(2) else {
                return At::Truncated;
            };
            if flags & !IFLAG_SIGNED != 0 {
                return At::Bad;
            }
            let sig = if flags & IFLAG_SIGNED != 0 {
                SIGNATURE_LEN
            } else {
                0
            };
            1 + 9 + f[1] as usize + 2 + sig
        }
        _ => return At::Bad,
    };
    if f.len() < len {
        return At::Truncated;
    }
    match RawFrame::parse(&f[..len]) {
        Ok(frame) => At::Frame(8 + len, micros, frame),
        Err(FrameError::UnknownMessage(_)) if !strict => {
            let (seq, sys, comp) = if f[0] == STX_V1 { (2, 3, 4) } else { (4, 5, 6) };
            At::Unknown(8 + len, (f[sys], f[comp], f[seq]))
        }
        Err(_) => At::Bad,
    }
}

/// A log as read.
struct Log {
    /// The decoded messages the view uses (HEARTBEAT, positions, home), in file order.
    msgs: Vec<Msg>,
    counts: FrameCounts,
    /// Times of the first and last valid records [µs].
    span: Option<(u64, u64)>,
    /// Per (system id, component id): frames received and frames missing from their
    /// sequence numbers, and the last sequence number.
    per_component: BTreeMap<(u8, u8), (u64, u64, u8)>,
}

/// Counts a frame of (system id, component id, sequence number) and the frames its sequence
/// number says were lost since the last one.
fn count_seq(per: &mut BTreeMap<(u8, u8), (u64, u64, u8)>, (sysid, compid, seq): (u8, u8, u8)) {
    match per.get_mut(&(sysid, compid)) {
        Some(c) => {
            c.0 += 1;
            c.1 += u64::from(seq.wrapping_sub(c.2).wrapping_sub(1));
            c.2 = seq;
        }
        None => {
            per.insert((sysid, compid), (1, 0, seq));
        }
    }
}

/// Reads every record of `bytes`, skipping what does not parse.
fn read_records(bytes: &[u8]) -> Log {
    let mut counts = FrameCounts::default();
    let mut msgs = Vec::new();
    let mut per_component: BTreeMap<(u8, u8), (u64, u64, u8)> = BTreeMap::new();
    let mut span: Option<(u64, u64)> = None;
    let mut at = 0usize;
    let mut last: Option<u64> = None;
    while at < bytes.len() {
        match record_at(bytes, at, last, false) {
            At::Frame(len, micros, frame) => {
                counts.frames += 1;
                last = Some(micros);
                span = Some(span.map_or((micros, micros), |(a, b)| (a.min(micros), b.max(micros))));
                at += len;
                count_seq(
                    &mut per_component,
                    (frame.sysid(), frame.compid(), frame.seq()),
                );
                if matches!(frame.msgid(), 0 | 32 | 33 | 242) {
                    match frame.decode() {
                        Ok(msg) => msgs.extend(Item::of(&msg).map(|item| Msg {
                            micros,
                            sysid: frame.sysid(),
                            compid: frame.compid(),
                            item,
                        })),
                        Err(_) => counts.undecoded += 1,
                    }
                }
            }
            At::Unknown(len, header) => {
                counts.unknown += 1;
                count_seq(&mut per_component, header);
                at += len;
            }
            At::Truncated => {
                counts.truncated = true;
                break;
            }
            At::Bad => {
                // On to the next offset where a record of a valid frame starts.
                counts.bad += 1;
                let next = (at + 1..bytes.len())
                    .find(|&p| matches!(record_at(bytes, p, last, true), At::Frame(..)));
                let to = next.unwrap_or(bytes.len());
                counts.bad_bytes += (to - at) as u64;
                at = to;
            }
        }
    }
    Log {
        msgs,
        counts,
        span,
        per_component,
    }
}

/// MAV_TYPE values that are not vehicles: ground stations, antenna trackers, companions and
/// peripherals (GIMBAL, ADSB, CAMERA, CHARGING_STATION, FLARM, SERVO, ODID, BATTERY,
/// PARACHUTE, LOG, OSD, IMU, GPS, WINCH, ILLUMINATOR).
const NOT_VEHICLES: [u32; 19] = [
    5, 6, 18, 26, 27, 30, 31, 32, 33, 34, 36, 37, 38, 39, 40, 41, 42, 44, 45,
];
/// MAV_AUTOPILOT_INVALID: a component that is no autopilot.
const AUTOPILOT_INVALID: u32 = 8;
const AUTOPILOT_ARDUPILOTMEGA: u32 = 3;
const AUTOPILOT_PX4: u32 = 12;
const AUTOPILOT_GENERIC: u32 = 0;
/// MAV_TYPE_GROUND_ROVER and MAV_TYPE_SURFACE_BOAT: ArduPilot's Rover firmware.
const ROVER_TYPES: [u32; 2] = [10, 11];

/// Whether a HEARTBEAT of `mavtype` from `autopilot` is a vehicle's.
pub fn is_vehicle(mavtype: u32, autopilot: u32) -> bool {
    autopilot != AUTOPILOT_INVALID && !NOT_VEHICLES.contains(&mavtype)
}

/// What a vehicle runs, from its HEARTBEAT: `ardupilot-rover`, `ardupilot`, `px4`, `formation`
/// (ours: MAV_AUTOPILOT_GENERIC on a ground rover) or `autopilot N`.
pub fn autopilot_name(mavtype: u32, autopilot: u32) -> String {
    match autopilot {
        AUTOPILOT_ARDUPILOTMEGA if ROVER_TYPES.contains(&mavtype) => "ardupilot-rover".into(),
        AUTOPILOT_ARDUPILOTMEGA => "ardupilot".into(),
        AUTOPILOT_PX4 => "px4".into(),
        AUTOPILOT_GENERIC if mavtype == 10 => "formation".into(),
        other => format!("autopilot {other}"),
    }
}

/// The name of `custom_mode` as the vehicle's autopilot's tools show it: ArduPilot Rover's
/// mode numbers (`Rover/mode.h`), PX4's main and sub mode (`px4_custom_mode.h`), ours
/// (HOLD 4, FORMATION 15); `mode N` otherwise.
pub fn mode_name(mavtype: u32, autopilot: u32, custom_mode: u32) -> String {
    match autopilot {
        AUTOPILOT_ARDUPILOTMEGA if ROVER_TYPES.contains(&mavtype) => {
            let name = match custom_mode {
                ardupilot_rover::MANUAL => "MANUAL",
                1 => "ACRO",
                3 => "STEERING",
                ardupilot_rover::HOLD => "HOLD",
                5 => "LOITER",
                6 => "FOLLOW",
                7 => "SIMPLE",
                ardupilot_rover::AUTO => "AUTO",
                ardupilot_rover::RTL => "RTL",
                ardupilot_rover::SMART_RTL => "SMART_RTL",
                ardupilot_rover::GUIDED => "GUIDED",
                ardupilot_rover::INITIALISING => "INITIALISING",
                other => return format!("mode {other}"),
            };
            name.into()
        }
        AUTOPILOT_PX4 => {
            let (main, sub) = px4::split(custom_mode);
            let auto = |sub: u8| match sub {
                1 => Some("READY"),
                2 => Some("TAKEOFF"),
                3 => Some("LOITER"),
                4 => Some("MISSION"),
                5 => Some("RTL"),
                6 => Some("LAND"),
                8 => Some("FOLLOW_TARGET"),
                9 => Some("PRECLAND"),
                10 => Some("VTOL_TAKEOFF"),
                _ => None,
            };
            match main {
                1 => "MANUAL".into(),
                2 => "ALTCTL".into(),
                3 if sub == 1 => "POSCTL.ORBIT".into(),
                3 => "POSCTL".into(),
                4 => match auto(sub) {
                    Some(s) => format!("AUTO.{s}"),
                    None => format!("AUTO.{sub}"),
                },
                5 => "ACRO".into(),
                6 => "OFFBOARD".into(),
                7 => "STABILIZED".into(),
                9 => "SIMPLE".into(),
                10 => "TERMINATION".into(),
                _ => format!("mode {main}.{sub}"),
            }
        }
        AUTOPILOT_GENERIC if mavtype == 10 => {
            match proto::contract::FlightMode::from_custom_mode(custom_mode) {
                Ok(m) => m.name().into(),
                Err(_) => format!("mode {custom_mode}"),
            }
        }
        _ => format!("mode {custom_mode}"),
    }
}

/// One vehicle as read: where it was and what it said.
#[derive(Default)]
struct Vehicle {
    /// The components whose HEARTBEAT made it a vehicle.
    components: Vec<u8>,
    mavtype: u32,
    autopilot: u32,
    /// (µs, north, east) from GLOBAL_POSITION_INT with a fix, about the home.
    global: Vec<(u64, f64, f64)>,
    /// (µs, x, y) from LOCAL_POSITION_NED.
    local: Vec<(u64, f64, f64)>,
    modes: Vec<(u64, String, bool)>,
    received: u64,
    drops: u64,
}

/// The position of `samples` (sorted by time) at `t` [µs]: linear between the two samples
/// about it, `None` before the first, after the last by more than [`STALE`], or across a gap
/// longer than that.
fn position_at(samples: &[(u64, f64, f64)], t: u64) -> Option<[f64; 2]> {
    let stale = (STALE * 1e6) as u64;
    let i = samples.partition_point(|s| s.0 <= t);
    if i == 0 {
        return None;
    }
    let a = samples[i - 1];
    match samples.get(i) {
        Some(b) if b.0 - a.0 <= stale => {
            let f = (t - a.0) as f64 / (b.0 - a.0) as f64;
            Some([a.1 + f * (b.1 - a.1), a.2 + f * (b.2 - a.2)])
        }
        _ if t - a.0 <= stale => Some([a.1, a.2]),
        _ => None,
    }
}

/// Reads the log at `path`. With `scenario`: its home is the local frame's origin, its leader's
/// system id the leader, its followers' offsets give their slots and formation errors, and
/// scenario time 0 is when the last of the scenario's vehicles in the log is first seen armed,
/// plus the scenario's delay (the ground station arms its fleet as it starts its clock at
/// t = -r). Without, the home is the log's first (HOME_POSITION, else the first
/// GLOBAL_POSITION_INT with a fix) and time is counted from the log's first record.
pub fn load(path: &Path, scenario: Option<&Scenario>) -> anyhow::Result<(RunInfo, TlogReplay)> {
    let bytes = read_regular_bytes(path)?;
    let log = read_records(&bytes);
    let (msgs, counts) = (&log.msgs, log.counts);
    let Some((t0, end)) = log.span else {
        bail!(
            "{} is not a tlog: none of its {} bytes is an 8-byte big-endian microsecond time \
             followed by a MAVLink 1 or 2 frame (gcs view reads a run's folder or a .tlog)",
            path.display(),
            bytes.len()
        );
    };
    // Vehicles, from their heartbeats.
    let mut vehicles: BTreeMap<u8, Vehicle> = BTreeMap::new();
    for m in msgs {
        if let Item::Heartbeat {
            mavtype: ty,
            autopilot: ap,
            ..
        } = m.item
        {
            if is_vehicle(ty, ap) {
                let v = vehicles.entry(m.sysid).or_default();
                if !v.components.contains(&m.compid) {
                    if v.components.is_empty() {
                        (v.mavtype, v.autopilot) = (ty, ap);
                    }
                    v.components.push(m.compid);
                }
            }
        }
    }
    if vehicles.is_empty() {
        bail!(
            "{}: {} MAVLink frames but no vehicle in them (no HEARTBEAT of a vehicle: only \
             ground stations, companions or peripherals)",
            path.display(),
            counts.frames
        );
    }
    // The home.
    let is_vehicle_msg = |m: &Msg| {
        vehicles
            .get(&m.sysid)
            .is_some_and(|v| v.components.contains(&m.compid))
    };
    let from_log = msgs
        .iter()
        .filter(|m| is_vehicle_msg(m))
        .find_map(|m| match m.item {
            Item::Home { lat, lon, alt } if lat != 0 || lon != 0 => {
                Some((lat, lon, f64::from(alt) * 1e-3, "HOME_POSITION"))
            }
            _ => None,
        })
        .or_else(|| {
            msgs.iter()
                .filter(|m| is_vehicle_msg(m))
                .find_map(|m| match m.item {
                    Item::Global { lat, lon, alt } if lat != 0 || lon != 0 => {
                        Some((lat, lon, f64::from(alt) * 1e-3, "GLOBAL_POSITION_INT"))
                    }
                    _ => None,
                })
        });
    let (home, home_from) = match (scenario, from_log) {
        (Some(s), _) => (Some(s.home), Some("scenario".to_string())),
        (None, Some((lat, lon, alt, from))) => {
            let alt = alt.clamp(
                proto::rover::HOME_ALT_RANGE.0,
                proto::rover::HOME_ALT_RANGE.1,
            );
            let h = Home::new(f64::from(lat) * 1e-7, f64::from(lon) * 1e-7, alt)
                .with_context(|| format!("{}: its home ({from})", path.display()))?;
            (Some(h), Some(from.to_string()))
        }
        (None, None) => (None, None),
    };
    // Each vehicle's messages.
    for m in msgs {
        let Some(v) = vehicles.get_mut(&m.sysid) else {
            continue;
        };
        if !v.components.contains(&m.compid) {
            continue;
        }
        match m.item {
            Item::Heartbeat {
                mavtype,
                autopilot,
                custom_mode,
                armed,
            } => {
                if mavtype != v.mavtype || autopilot != v.autopilot {
                    continue;
                }
                let name = mode_name(v.mavtype, v.autopilot, custom_mode);
                if v.modes.last().is_none_or(|l| l.1 != name || l.2 != armed) {
                    v.modes.push((m.micros, name, armed));
                }
            }
            Item::Global { lat, lon, .. } if lat != 0 || lon != 0 => {
                if let Some(h) = &home {
                    let (n, e) = h.to_local(f64::from(lat) * 1e-7, f64::from(lon) * 1e-7);
                    v.global.push((m.micros, n, e));
                }
            }
            Item::Local { x, y } => {
                v.local.push((m.micros, f64::from(x), f64::from(y)));
            }
            _ => {}
        }
    }
    for (id, v) in vehicles.iter_mut() {
        for c in &v.components {
            if let Some(&(received, drops, _)) = log.per_component.get(&(*id, *c)) {
                v.received += received;
                v.drops += drops;
            }
        }
        v.global.sort_by_key(|s| s.0);
        v.local.sort_by_key(|s| s.0);
    }

    // Rows: the scenario's vehicles in its order (leader first), then the others by id.
    let mut order: Vec<(u8, String)> = Vec::new();
    if let Some(s) = scenario {
        for (i, r) in s.robots().enumerate() {
            let role = if i == 0 {
                "leader".to_string()
            } else {
                format!("follower{i}")
            };
            order.push((r.system_id, role));
        }
    }
    for (id, v) in &vehicles {
        if !order.iter().any(|o| o.0 == *id) {
            order.push((*id, autopilot_name(v.mavtype, v.autopilot)));
        }
    }
    // Time: samples on a REPLAY_RATE grid over the log's span.
    let span = (end - t0) as f64 * 1e-6;
    let step = (1.0 / REPLAY_RATE).max(span / MAX_SAMPLES as f64);
    let n = (span / step).floor() as usize + 1;
    let origin = match scenario {
        Some(s) => scenario_origin(s, &vehicles).map(|armed| armed + (s.delay * 1e6) as u64),
        None => None,
    }
    .unwrap_or(t0);
    let times: Vec<u64> = (0..n)
        .map(|k| t0 + (k as f64 * step * 1e6) as u64)
        .collect();
    let t: Vec<f64> = times
        .iter()
        .map(|&u| (u as f64 - origin as f64) * 1e-6)
        .collect();
    let track_of = |id: u8| -> Vec<Option<[f64; 2]>> {
        let Some(v) = vehicles.get(&id) else {
            return vec![None; n];
        };
        let samples = if v.global.is_empty() {
            &v.local
        } else {
            &v.global
        };
        times.iter().map(|&u| position_at(samples, u)).collect()
    };
    let leader = track_of(order[0].0);
    let from = scenario.map_or(Scenario::paper().metrics.from, |s| s.metrics.from);
    let mut followers = Vec::new();
    let mut pooled = (0.0, 0u64);
    let mut stacked: Vec<Option<f64>> = vec![scenario.map(|_| 0.0); n];
    for (k, (id, _)) in order.iter().enumerate().skip(1) {
        let pos = track_of(*id);
        let mut f = Track {
            target: vec![None; n],
            err: vec![None; n],
            ..Track::default()
        };
        let spec = scenario.and_then(|s| s.followers.get(k - 1));
        if let Some(spec) = spec {
            let mut slots = vec![None; n];
            let (mut sum, mut cnt) = (0.0, 0u64);
            for i in 0..n {
                let Some(l) = leader[i] else {
                    stacked[i] = None;
                    continue;
                };
                let off = spec.schedule.offset(t[i]);
                let slot = [l[0] + off[0], l[1] + off[1]];
                slots[i] = Some(slot);
                match pos[i] {
                    Some(p) => {
                        let e = (p[0] - slot[0]).hypot(p[1] - slot[1]);
                        f.err[i] = Some(e);
                        if let Some(s) = stacked[i].as_mut() {
                            *s += e * e;
                        }
                        if t[i] >= from {
                            sum += e * e;
                            cnt += 1;
                        }
                    }
                    None => stacked[i] = None,
                }
            }
            f.slot = Some(slots);
            f.samples = cnt;
            f.rms = (cnt > 0).then(|| (sum / cnt as f64).sqrt());
            pooled.0 += sum;
            pooled.1 += cnt;
        }
        f.pos = pos;
        followers.push(f);
    }
    let has_followers = scenario.is_some_and(|s| !s.followers.is_empty());
    let formation_error: Vec<Option<f64>> = stacked
        .into_iter()
        .map(|s| s.filter(|_| has_followers).map(f64::sqrt))
        .collect();
    let rows: Vec<VehicleRow> = order
        .iter()
        .map(|(id, role)| {
            let v = vehicles.get(id);
            VehicleRow {
                sysid: Some(*id),
                role: role.clone(),
                // A log says nothing of a link; a scenario vehicle it does not hold is absent.
                link: v.is_none().then(|| "absent".to_string()),
                mode: v.and_then(|v| v.modes.last()).map(|m| m.1.clone()),
                note: v.map(|v| {
                    let what = autopilot_name(v.mavtype, v.autopilot);
                    let from = if !v.global.is_empty() {
                        "GLOBAL_POSITION_INT"
                    } else if !v.local.is_empty() {
                        "LOCAL_POSITION_NED"
                    } else {
                        "no position"
                    };
                    format!("{what}; {from}")
                }),
                rate: v.map(|v| v.received as f64 / span.max(1e-9)),
                received: v.map(|v| v.received),
                drops: v.map(|v| v.drops),
                ..VehicleRow::default()
            }
        })
        .collect();
    let modes: Vec<Vec<ModeChange>> = order
        .iter()
        .map(|(id, _)| {
            vehicles.get(id).map_or_else(Vec::new, |v| {
                v.modes
                    .iter()
                    .map(|(u, mode, armed)| ModeChange {
                        t: (*u as f64 - origin as f64) * 1e-6,
                        mode: mode.clone(),
                        armed: *armed,
                    })
                    .collect()
            })
        })
        .collect();
    let file = path
        .file_name()
        .map(|f| f.to_string_lossy().into_owned())
        .unwrap_or_default();
    let run = TlogRun {
        predictor: "tlog".into(),
        summary: None,
        arrived: vec![None; n],
        prediction_error: vec![None; n],
        formation_error,
        leader,
        followers,
        formation_rms: (pooled.1 > 0).then(|| (pooled.0 / pooled.1 as f64).sqrt()),
        file,
        t,
    };
    let info = RunInfo {
        mode: "replay",
        source: "tlog",
        scenario: scenario.map_or_else(|| "tlog".to_string(), |s| s.name.clone()),
        predictors: vec!["tlog".into()],
        delay: scenario.map(|s| s.delay),
        duration: run.t.last().copied(),
        switches: scenario.map(super::switch_times).unwrap_or_default(),
        metrics_from: from,
        followers: run.followers.len(),
        dir: Some(path.display().to_string()),
        leader: scenario.is_some(),
        home: home.map(|h| [h.lat(), h.lon()]),
        tiles: None,
    };
    Ok((
        info,
        TlogReplay {
            runs: vec![run],
            vehicles: rows,
            modes,
            frames: counts,
            home_from,
        },
    ))
}

/// When the last of the scenario's vehicles in the log is first seen armed [µs], if every
/// one of them is.
fn scenario_origin(s: &Scenario, vehicles: &BTreeMap<u8, Vehicle>) -> Option<u64> {
    let mut last = None;
    for r in s.robots() {
        let Some(v) = vehicles.get(&r.system_id) else {
            continue;
        };
        let armed = v.modes.iter().find(|m| m.2)?.0;
        last = Some(last.map_or(armed, |l: u64| l.max(armed)));
    }
    last
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::dialect::{
        MavAutopilot, MavModeFlag, MavType, GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA,
        HOME_POSITION_DATA, LOCAL_POSITION_NED_DATA,
    };
    use proto::frame::encode_v2;
    use proto::tlog::TlogWriter;

    const T0: u64 = 1_700_000_000_000_000;

    fn heartbeat(mavtype: MavType, autopilot: MavAutopilot, mode: u32, armed: bool) -> MavMessage {
        let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        base_mode.set(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED, armed);
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: mode,
            mavtype,
            autopilot,
            base_mode,
            ..HEARTBEAT_DATA::default()
        })
    }

    fn global(home: &Home, north: f64, east: f64) -> MavMessage {
        let (lat, lon) = home.to_geodetic(north, east);
        MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            lat: (lat * 1e7).round() as i32,
            lon: (lon * 1e7).round() as i32,
            ..GLOBAL_POSITION_INT_DATA::default()
        })
    }

    /// A log of a ground station (255), an ArduPilot rover (7) that boots, gets a fix and
    /// drives north at 1 m/s in GUIDED, and a PX4 rover (9) with local positions only; with a
    /// record of garbage, a frame outside the common dialect, a lost frame and a cut-off end.
    fn log(path: &Path) -> Home {
        let home = Home::new(47.397742, 8.545594, 488.0).unwrap();
        let mut w = TlogWriter::create(path).unwrap();
        let mut seq: BTreeMap<u8, u8> = BTreeMap::new();
        fn put(
            w: &mut TlogWriter<std::fs::File>,
            seq: &mut BTreeMap<u8, u8>,
            t: f64,
            sysid: u8,
            m: MavMessage,
        ) {
            let s = seq.entry(sysid).or_insert(0u8);
            w.write(T0 + (t * 1e6) as u64, &encode_v2(&m, sysid, 1, *s))
                .unwrap();
            *s = s.wrapping_add(1);
        }
        let rover = |mode, armed| {
            heartbeat(
                MavType::MAV_TYPE_GROUND_ROVER,
                MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                mode,
                armed,
            )
        };
        put(
            &mut w,
            &mut seq,
            0.0,
            255,
            heartbeat(
                MavType::MAV_TYPE_GCS,
                MavAutopilot::MAV_AUTOPILOT_INVALID,
                0,
                false,
            ),
        );
        // A ground station's own position is no vehicle's, nor the home.
        put(&mut w, &mut seq, 0.0, 255, global(&Home::SITL, 0.0, 0.0));
        put(
            &mut w,
            &mut seq,
            0.0,
            7,
            rover(ardupilot_rover::INITIALISING, false),
        );
        // No fix yet: lat/lon 0.
        put(
            &mut w,
            &mut seq,
            0.5,
            7,
            MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA::default()),
        );
        put(
            &mut w,
            &mut seq,
            1.0,
            7,
            rover(ardupilot_rover::MANUAL, false),
        );
        let (lat, lon) = home.to_geodetic(0.0, 0.0);
        put(
            &mut w,
            &mut seq,
            1.0,
            7,
            MavMessage::HOME_POSITION(HOME_POSITION_DATA {
                latitude: (lat * 1e7).round() as i32,
                longitude: (lon * 1e7).round() as i32,
                altitude: 488_000,
                ..HOME_POSITION_DATA::default()
            }),
        );
        put(
            &mut w,
            &mut seq,
            2.0,
            9,
            heartbeat(
                MavType::MAV_TYPE_GROUND_ROVER,
                MavAutopilot::MAV_AUTOPILOT_PX4,
                px4::custom_mode(px4::MAIN_OFFBOARD, 0),
                true,
            ),
        );
        put(
            &mut w,
            &mut seq,
            2.0,
            7,
            rover(ardupilot_rover::GUIDED, true),
        );
        for k in 0..=40 {
            let t = 2.0 + k as f64 * 0.1;
            put(&mut w, &mut seq, t, 7, global(&home, t - 2.0, 5.0));
            put(
                &mut w,
                &mut seq,
                t,
                9,
                MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                    x: -3.0,
                    y: (t - 2.0) as f32,
                    ..LOCAL_POSITION_NED_DATA::default()
                }),
            );
            if k == 10 {
                // A frame this dialect does not know, stepped over by its length.
                let s7 = seq.get_mut(&7).unwrap();
                let mut unknown = encode_v2(&rover(0, true), 7, 1, *s7);
                *s7 = s7.wrapping_add(1);
                unknown[7] = 0x96; // message id 150 (ArduPilot's SENSOR_OFFSETS)
                w.write(T0 + 3_050_000, &unknown).unwrap();
            }
            if k == 20 {
                // Garbage where a record should be.
                w.write(T0, b"\xff\x00garbage-garbage").unwrap();
                // One frame of 9 is lost on the way.
                seq.insert(9, seq[&9].wrapping_add(1));
            }
        }
        put(&mut w, &mut seq, 6.0, 7, rover(ardupilot_rover::HOLD, true));
        let mut bytes = w.into_inner().unwrap();
        // Cut off inside the last record.
        use std::io::Write;
        bytes.write_all(&T0.to_be_bytes()).unwrap();
        bytes.write_all(&[0xfd, 9, 0]).unwrap();
        home
    }

    fn scratch(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("gcs-view-tlog-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn vehicles_tracks_modes_and_counts_of_a_foreign_log() {
        let dir = scratch("foreign");
        let path = dir.join("t.tlog");
        let home = log(&path);
        let (info, r) = load(&path, None).unwrap();
        assert_eq!(info.source, "tlog");
        assert!(!info.leader);
        assert_eq!(info.home, Some([home.lat(), home.lon()]));
        assert_eq!(r.home_from.as_deref(), Some("HOME_POSITION"));
        let ids: Vec<Option<u8>> = r.vehicles.iter().map(|v| v.sysid).collect();
        assert_eq!(ids, [Some(7), Some(9)], "the ground station is no vehicle");
        assert_eq!(r.vehicles[0].role, "ardupilot-rover");
        assert_eq!(r.vehicles[1].role, "px4");
        let modes: Vec<(&str, bool)> = r.modes[0]
            .iter()
            .map(|m| (m.mode.as_str(), m.armed))
            .collect();
        assert_eq!(
            modes,
            [
                ("INITIALISING", false),
                ("MANUAL", false),
                ("GUIDED", true),
                ("HOLD", true)
            ]
        );
        assert_eq!(r.modes[1][0].mode, "OFFBOARD");
        assert!((r.modes[0][2].t - 2.0).abs() < 1e-9);
        // The garbage record, the unknown frame, the cut-off end.
        assert_eq!(r.frames.bad, 1, "{:?}", r.frames);
        assert_eq!(r.frames.bad_bytes, 8 + 17);
        assert_eq!(r.frames.unknown, 1);
        assert!(r.frames.truncated);
        // One frame of 9 missing from its sequence numbers.
        assert_eq!(r.vehicles[1].drops, Some(1));
        assert_eq!(r.vehicles[0].drops, Some(0));
        // 7 at 1 m/s north of 5 m east, from t = 2 s; none before its fix.
        let run = &r.runs[0];
        for (i, t) in run.t.iter().enumerate() {
            match run.leader[i] {
                Some(p) if (2.0..=6.0).contains(t) => {
                    assert!((p[0] - (t - 2.0).min(4.0)).abs() < 0.01, "{t}: {p:?}");
                    assert!((p[1] - 5.0).abs() < 0.01, "{t}: {p:?}");
                }
                None if *t < 2.0 => {}
                other => panic!("7 at {t}: {other:?}"),
            }
        }
        // 9 from its LOCAL_POSITION_NED.
        let k = run.t.iter().position(|t| (t - 3.0).abs() < 1e-6).unwrap();
        let p = run.followers[0].pos[k].unwrap();
        assert!(
            (p[0] + 3.0).abs() < 1e-6 && (p[1] - 1.0).abs() < 1e-6,
            "{p:?}"
        );
        // No scenario: no formation error.
        assert!(run.formation_error.iter().all(Option::is_none));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_file_that_is_no_tlog_or_has_no_vehicle_is_refused_by_name() {
        let dir = scratch("refused");
        let csv = dir.join("formation.csv");
        std::fs::write(&csv, "t,leader_x\n0,1\n".repeat(100)).unwrap();
        let e = load(&csv, None).unwrap_err().to_string();
        assert!(e.contains("formation.csv is not a tlog"), "{e}");
        let gcs_only = dir.join("gcs.tlog");
        let mut w = TlogWriter::create(&gcs_only).unwrap();
        let hb = heartbeat(
            MavType::MAV_TYPE_GCS,
            MavAutopilot::MAV_AUTOPILOT_INVALID,
            0,
            false,
        );
        w.write(T0, &encode_v2(&hb, 255, 190, 0)).unwrap();
        drop(w);
        let e = load(&gcs_only, None).unwrap_err().to_string();
        assert!(
            e.contains("gcs.tlog: 1 MAVLink frames but no vehicle"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn modes_are_named_as_each_autopilot_names_them() {
        let rover = |m| mode_name(10, AUTOPILOT_ARDUPILOTMEGA, m);
        let names: Vec<String> = [0, 1, 3, 4, 5, 6, 7, 10, 11, 12, 15, 16, 99]
            .map(rover)
            .into();
        assert_eq!(
            names,
            [
                "MANUAL",
                "ACRO",
                "STEERING",
                "HOLD",
                "LOITER",
                "FOLLOW",
                "SIMPLE",
                "AUTO",
                "RTL",
                "SMART_RTL",
                "GUIDED",
                "INITIALISING",
                "mode 99"
            ]
        );
        let p = |main, sub| mode_name(10, AUTOPILOT_PX4, px4::custom_mode(main, sub));
        assert_eq!(p(6, 0), "OFFBOARD");
        assert_eq!(p(4, 3), "AUTO.LOITER");
        assert_eq!(p(4, 4), "AUTO.MISSION");
        assert_eq!(p(1, 0), "MANUAL");
        assert_eq!(p(3, 0), "POSCTL");
        assert_eq!(mode_name(10, AUTOPILOT_GENERIC, 15), "FORMATION");
        assert_eq!(mode_name(10, AUTOPILOT_GENERIC, 4), "HOLD");
        // Copter's numbers are not Rover's.
        assert_eq!(mode_name(2, AUTOPILOT_ARDUPILOTMEGA, 4), "mode 4");
        assert!(!is_vehicle(6, AUTOPILOT_INVALID));
        assert!(
            !is_vehicle(18, AUTOPILOT_ARDUPILOTMEGA),
            "a companion computer"
        );
        assert!(!is_vehicle(26, AUTOPILOT_ARDUPILOTMEGA), "a gimbal");
        assert!(!is_vehicle(10, AUTOPILOT_INVALID));
        assert!(is_vehicle(10, AUTOPILOT_ARDUPILOTMEGA));
        assert!(is_vehicle(2, AUTOPILOT_PX4));
    }
}
