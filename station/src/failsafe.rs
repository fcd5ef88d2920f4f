//! A stock follower's own failsafe for a lost ground station, checked (and on ArduPilot made
//! sure of) through the parameter protocol, as a pure core.
//!
//! When the ground station dies, nothing it does can stop a follower any more: the
//! firmware's own failsafe must. What each firmware does, from its sources and measured on
//! its SITL (docs/rovers.md, "Failsafes"):
//! - **ArduPilot Rover** (`Rover::gcs_failsafe_check`, `failsafe_trigger`): with
//!   `FS_GCS_ENABLE` 1, once no heartbeat of the ground station (system id 255) came for
//!   `FS_GCS_TIMEOUT` s (default 5) and that lasted `FS_TIMEOUT` s more (default 1.5),
//!   `FS_ACTION` (default 2, Hold) and STATUSTEXT "GCS Failsafe". `FS_GCS_ENABLE` defaults to
//!   0: then a GUIDED rover only stops when its last target is 3 s old, and stays armed in
//!   GUIDED.
//! - **PX4**: Offboard without setpoints for `COM_OF_LOSS_T` s (default 1) falls back to
//!   `COM_OBL_RC_ACT`, whose default (0, Position) needs an RC and without one falls through
//!   to `NAV_RCL_ACT` (default 2, Return): the SIH rover drove home across the formation and
//!   disarmed (docs/rovers.md). A lost data link for `COM_DL_LOSS_T` s triggers `NAV_DLL_ACT`
//!   (default 0, none).
//!
//! Each stock follower's parameters are read with PARAM_REQUEST_READ by name once it is heard
//! ([`FailsafeChecks::start`]), retried at its retry period up to [`READ_TRIES`] times. With
//! [`FailsafePolicy::Enable`] (the default) the one parameter that decides whether it holds
//! is set where it does not ([`fix`]: ArduPilot's `FS_GCS_ENABLE` 0 -> 1, PX4's
//! `COM_OBL_RC_ACT` -> 5, Hold) with PARAM_SET, confirmed by the PARAM_VALUE the firmware
//! echoes; everything is reported (events, `vehicles.json`). With [`FailsafePolicy::Check`]
//! nothing is changed and a failsafe that would not hold is a warning.
//!
//! Values: ArduPilot sends every parameter as the float of its value; PX4 sends integers
//! bytewise (`MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE`): the float's bits are the
//! integer's. [`decode_value`] reads both.
//!
//! Time: `now` is seconds on the ground station's clock. Nothing here reads a clock.

use crate::commander::{due, earliest, retry_period};
use proto::autopilot::Autopilot;
use proto::contract::VEHICLE_COMPONENT_ID;
use proto::dialect::{MavParamType, PARAM_REQUEST_READ_DATA, PARAM_SET_DATA, PARAM_VALUE_DATA};
use proto::MavMessage;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;

/// How often a parameter is asked for without an answer before it is reported missing.
pub const READ_TRIES: u32 = 5;

/// ArduPilot's GCS failsafe switch.
pub const FS_GCS_ENABLE: &str = "FS_GCS_ENABLE";

/// What the ground station does about a follower's failsafe parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FailsafePolicy {
    /// Read and report them; enable ArduPilot's GCS failsafe where it is off.
    #[default]
    Enable,
    /// Read and report them only (a disabled failsafe is a warning).
    Check,
    /// Leave them alone.
    Off,
}

impl FailsafePolicy {
    /// Its name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            FailsafePolicy::Enable => "enable",
            FailsafePolicy::Check => "check",
            FailsafePolicy::Off => "off",
        }
    }
}

impl fmt::Display for FailsafePolicy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for FailsafePolicy {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "enable" => Ok(FailsafePolicy::Enable),
            "check" => Ok(FailsafePolicy::Check),
            "off" => Ok(FailsafePolicy::Off),
            _ => Err(format!(
                "unknown failsafe policy `{s}` (allowed: enable, check, off)"
            )),
        }
    }
}

/// The parameters read from a follower running `autopilot`.
pub fn watched(autopilot: Autopilot) -> &'static [&'static str] {
    match autopilot {
        Autopilot::ArdupilotRover => &[FS_GCS_ENABLE, "FS_GCS_TIMEOUT", "FS_TIMEOUT", "FS_ACTION"],
        Autopilot::Px4 => &[
            "COM_OF_LOSS_T",
            "COM_OBL_RC_ACT",
            "NAV_RCL_ACT",
            "NAV_DLL_ACT",
            "COM_DL_LOSS_T",
        ],
        Autopilot::Formation => &[],
    }
}

/// The parameter that decides whether `autopilot` holds by itself when the ground station is
/// lost, and the value it needs, if `value` is not it: ArduPilot's `FS_GCS_ENABLE` (0 off ->
/// 1), PX4's `COM_OBL_RC_ACT` (anything -> 5, Hold), with the type it is sent as.
pub fn fix(autopilot: Autopilot, name: &str, value: f64) -> Option<(f64, MavParamType)> {
    match (autopilot, name) {
        (Autopilot::ArdupilotRover, FS_GCS_ENABLE) if value == 0.0 => {
            Some((1.0, MavParamType::MAV_PARAM_TYPE_INT8))
        }
        (Autopilot::Px4, "COM_OBL_RC_ACT") if value != 5.0 => {
            Some((5.0, MavParamType::MAV_PARAM_TYPE_INT32))
        }
        _ => None,
    }
}

/// A PARAM_VALUE's value as a number: ArduPilot's as the float it is; PX4's integers from the
/// float's bits.
pub fn decode_value(autopilot: Autopilot, d: &PARAM_VALUE_DATA) -> f64 {
    use MavParamType as T;
    let bytewise = autopilot == Autopilot::Px4;
    let bits = d.param_value.to_bits();
    match (bytewise, d.param_type) {
        (true, T::MAV_PARAM_TYPE_INT32) => f64::from(bits as i32),
        (true, T::MAV_PARAM_TYPE_UINT32) => f64::from(bits),
        (true, T::MAV_PARAM_TYPE_INT16) => f64::from(bits as u16 as i16),
        (true, T::MAV_PARAM_TYPE_UINT16) => f64::from(bits as u16),
        (true, T::MAV_PARAM_TYPE_INT8) => f64::from(bits as u8 as i8),
        (true, T::MAV_PARAM_TYPE_UINT8) => f64::from(bits as u8),
        _ => f64::from(d.param_value),
    }
}

/// A parameter id field's text (up to its first NUL).
fn param_name(id: &[u8]) -> String {
    let end = id.iter().position(|b| *b == 0).unwrap_or(id.len());
    String::from_utf8_lossy(&id[..end]).into_owned()
}

/// Something the checks want logged.
#[derive(Debug, Clone, PartialEq)]
pub enum FailsafeEvent {
    /// Every watched parameter was read: their values.
    Read(Vec<(String, f64)>),
    /// A parameter was set: its name, the value before, the value after.
    Set(String, f64, f64),
    /// The vehicle's failsafe for a lost ground station is off and was left so.
    Disabled(String),
    /// These parameters gave no answer after [`READ_TRIES`] tries.
    NoAnswer(Vec<String>),
}

/// One follower's failsafe parameters.
#[derive(Debug, Clone, Serialize)]
pub struct VehicleFailsafe {
    /// Its autopilot.
    pub autopilot: Autopilot,
    /// Values read, by name.
    pub values: BTreeMap<String, f64>,
    /// Parameters set: (name, before, after).
    pub set: Vec<(String, f64, f64)>,
    /// Parameters that never answered.
    pub missing: Vec<String>,
    #[serde(skip)]
    tries: u32,
    #[serde(skip)]
    next_try: Option<f64>,
    #[serde(skip)]
    retry: f64,
    #[serde(skip)]
    setting: Option<(String, f64, f64)>,
    #[serde(skip)]
    set_type: MavParamType,
    #[serde(skip)]
    reported: bool,
}

/// The failsafe checks of every stock follower.
#[derive(Debug, Clone, Default)]
pub struct FailsafeChecks {
    policy: FailsafePolicy,
    vehicles: BTreeMap<u8, VehicleFailsafe>,
    events: Vec<(f64, u8, FailsafeEvent)>,
}

impl FailsafeChecks {
    /// Checks under `policy`.
    pub fn new(policy: FailsafePolicy) -> Self {
        Self {
            policy,
            ..Self::default()
        }
    }

    /// Follower `id` runs `autopilot` behind a link that delays commands by `delay` [s].
    pub fn add(&mut self, id: u8, autopilot: Autopilot, delay: f64) {
        if self.policy == FailsafePolicy::Off || watched(autopilot).is_empty() {
            return;
        }
        self.vehicles.insert(
            id,
            VehicleFailsafe {
                autopilot,
                values: BTreeMap::new(),
                set: Vec::new(),
                missing: Vec::new(),
                tries: 0,
                next_try: None,
                retry: retry_period(delay),
                setting: None,
                set_type: MavParamType::MAV_PARAM_TYPE_INT8,
                reported: false,
            },
        );
    }

    /// Every follower's state.
    pub fn vehicles(&self) -> &BTreeMap<u8, VehicleFailsafe> {
        &self.vehicles
    }

    /// Follower `id` was heard at `now`: the first time (or after a restart, `again`) its
    /// parameters are read.
    pub fn start(&mut self, now: f64, id: u8, again: bool) {
        if let Some(v) = self.vehicles.get_mut(&id) {
            if (v.next_try.is_none() && v.tries == 0) || again {
                v.values.clear();
                v.missing.clear();
                v.tries = 0;
                v.setting = None;
                v.reported = false;
                v.next_try = Some(now);
            }
        }
    }

    /// A PARAM_VALUE from `id` at `now`.
    pub fn on_value(&mut self, now: f64, id: u8, d: &PARAM_VALUE_DATA) {
        let policy = self.policy;
        let Some(v) = self.vehicles.get_mut(&id) else {
            return;
        };
        let name = param_name(&d.param_id[..]);
        if !watched(v.autopilot).contains(&name.as_str()) {
            return;
        }
        let value = decode_value(v.autopilot, d);
        v.values.insert(name.clone(), value);
        if let Some((n, before, after)) = v.setting.clone() {
            if n == name && value == after {
                v.setting = None;
                v.set.push((n.clone(), before, after));
                self.events
                    .push((now, id, FailsafeEvent::Set(n, before, after)));
            }
        }
        let all = watched(v.autopilot)
            .iter()
            .all(|p| v.values.contains_key(*p));
        if all && !v.reported {
            v.reported = true;
            let read = watched(v.autopilot)
                .iter()
                .map(|p| (p.to_string(), v.values[*p]))
                .collect();
            self.events.push((now, id, FailsafeEvent::Read(read)));
            let needed = watched(v.autopilot).iter().find_map(|p| {
                fix(v.autopilot, p, v.values[*p]).map(|(want, ty)| (p.to_string(), want, ty))
            });
            if let Some((name, want, ty)) = needed {
                match policy {
                    FailsafePolicy::Enable => {
                        let before = v.values[&name];
                        v.setting = Some((name, before, want));
                        v.set_type = ty;
                        v.tries = 0;
                        v.next_try = Some(now);
                    }
                    _ => self.events.push((now, id, FailsafeEvent::Disabled(name))),
                }
            }
        }
        if all && v.setting.is_none() {
            v.next_try = None;
        }
    }

    /// Station time of the next request due.
    pub fn next_deadline(&self) -> f64 {
        earliest(self.vehicles.values().filter_map(|v| v.next_try))
    }

    /// The requests due at `now`, as (target system id, message).
    pub fn poll(&mut self, now: f64) -> Vec<(u8, MavMessage)> {
        let mut out = Vec::new();
        for (&id, v) in &mut self.vehicles {
            if !due(&mut v.next_try, now, v.retry) {
                continue;
            }
            if v.tries >= READ_TRIES {
                v.next_try = None;
                let missing: Vec<String> = match &v.setting {
                    Some((n, _, _)) => vec![n.clone()],
                    None => watched(v.autopilot)
                        .iter()
                        .filter(|p| !v.values.contains_key(**p))
                        .map(|p| p.to_string())
                        .collect(),
                };
                v.setting = None;
                v.missing = missing.clone();
                self.events
                    .push((now, id, FailsafeEvent::NoAnswer(missing)));
                continue;
            }
            v.tries += 1;
            match &v.setting {
                Some((name, _, after)) => {
                    out.push((id, param_set(v.autopilot, id, name, *after, v.set_type)))
                }
                None => {
                    for p in watched(v.autopilot) {
                        if !v.values.contains_key(*p) {
                            out.push((id, param_read(id, p)));
                        }
                    }
                }
            }
        }
        out
    }

    /// Events since the last call: (station time, system id, event).
    pub fn take_events(&mut self) -> Vec<(f64, u8, FailsafeEvent)> {
        std::mem::take(&mut self.events)
    }
}

/// A parameter id field from `name` (at most 16 bytes, NUL-padded).
fn id_field(name: &str) -> [u8; 16] {
    let mut id = [0u8; 16];
    for (d, s) in id.iter_mut().zip(name.bytes()) {
        *d = s;
    }
    id
}

/// PARAM_REQUEST_READ of `name` from `target`.
pub fn param_read(target: u8, name: &str) -> MavMessage {
    MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system: target,
        target_component: VEHICLE_COMPONENT_ID,
        param_id: id_field(name).into(),
    })
}

/// PARAM_SET of `name` to `value` (of type `ty`) on `target` running `autopilot`: the float
/// of the value for ArduPilot, an integer's bits for PX4 ([`decode_value`]).
pub fn param_set(
    autopilot: Autopilot,
    target: u8,
    name: &str,
    value: f64,
    ty: MavParamType,
) -> MavMessage {
    use MavParamType as T;
    let bytewise = autopilot == Autopilot::Px4
        && matches!(
            ty,
            T::MAV_PARAM_TYPE_INT32
                | T::MAV_PARAM_TYPE_UINT32
                | T::MAV_PARAM_TYPE_INT16
                | T::MAV_PARAM_TYPE_UINT16
                | T::MAV_PARAM_TYPE_INT8
                | T::MAV_PARAM_TYPE_UINT8
        );
    let param_value = if bytewise {
        f32::from_bits(value as i32 as u32)
    } else {
        value as f32
    };
    MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value,
        target_system: target,
        target_component: VEHICLE_COMPONENT_ID,
        param_id: id_field(name).into(),
        param_type: ty,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn value(name: &str, v: f32, ty: MavParamType) -> PARAM_VALUE_DATA {
        PARAM_VALUE_DATA {
            param_value: v,
            param_count: 1,
            param_index: 0,
            param_id: id_field(name).into(),
            param_type: ty,
        }
    }

    fn names(out: &[(u8, MavMessage)]) -> Vec<(u8, String, Option<f32>)> {
        out.iter()
            .map(|(id, m)| match m {
                MavMessage::PARAM_REQUEST_READ(d) => (*id, param_name(&d.param_id[..]), None),
                MavMessage::PARAM_SET(d) => (*id, param_name(&d.param_id[..]), Some(d.param_value)),
                other => panic!("{other:?}"),
            })
            .collect()
    }

    #[test]
    fn an_ardupilot_gcs_failsafe_that_is_off_is_read_set_and_confirmed() {
        let mut c = FailsafeChecks::new(FailsafePolicy::Enable);
        c.add(2, Autopilot::ArdupilotRover, 0.4);
        c.add(3, Autopilot::Formation, 0.4);
        assert!(c.poll(0.0).is_empty(), "nothing before it is heard");
        c.start(0.0, 2, false);
        let out = names(&c.poll(0.0));
        assert_eq!(
            out,
            vec![
                (2, "FS_GCS_ENABLE".into(), None),
                (2, "FS_GCS_TIMEOUT".into(), None),
                (2, "FS_TIMEOUT".into(), None),
                (2, "FS_ACTION".into(), None)
            ]
        );
        let i8 = MavParamType::MAV_PARAM_TYPE_INT8;
        let f = MavParamType::MAV_PARAM_TYPE_REAL32;
        c.on_value(0.5, 2, &value("FS_GCS_ENABLE", 0.0, i8));
        c.on_value(0.5, 2, &value("FS_GCS_TIMEOUT", 5.0, f));
        c.on_value(0.5, 2, &value("FS_TIMEOUT", 1.5, f));
        // One unanswered: asked again after the retry period (0.5 + 2 x 0.4 s).
        assert!(c.poll(1.0).is_empty());
        assert_eq!(names(&c.poll(1.3)), vec![(2, "FS_ACTION".into(), None)]);
        c.on_value(1.6, 2, &value("FS_ACTION", 2.0, i8));
        // Read: the failsafe is off, so it is set.
        assert_eq!(
            names(&c.poll(1.6)),
            vec![(2, "FS_GCS_ENABLE".into(), Some(1.0))]
        );
        c.on_value(2.0, 2, &value("FS_GCS_ENABLE", 1.0, i8));
        assert_eq!(c.next_deadline(), f64::INFINITY, "done");
        let v = &c.vehicles()[&2];
        assert_eq!(v.set, vec![("FS_GCS_ENABLE".into(), 0.0, 1.0)]);
        assert_eq!(v.values["FS_TIMEOUT"], 1.5);
        let events: Vec<_> = c.take_events().into_iter().map(|e| e.2).collect();
        assert_eq!(
            events,
            vec![
                FailsafeEvent::Read(vec![
                    ("FS_GCS_ENABLE".into(), 0.0),
                    ("FS_GCS_TIMEOUT".into(), 5.0),
                    ("FS_TIMEOUT".into(), 1.5),
                    ("FS_ACTION".into(), 2.0)
                ]),
                FailsafeEvent::Set("FS_GCS_ENABLE".into(), 0.0, 1.0)
            ]
        );
        assert!(
            !c.vehicles().contains_key(&3),
            "ours have no such parameters"
        );
    }

    #[test]
    fn check_only_reports_and_silence_is_reported_after_the_tries() {
        let mut c = FailsafeChecks::new(FailsafePolicy::Check);
        c.add(2, Autopilot::ArdupilotRover, 0.0);
        c.add(4, Autopilot::Px4, 0.0);
        c.start(0.0, 2, false);
        c.start(0.0, 4, false);
        c.poll(0.0);
        let i8 = MavParamType::MAV_PARAM_TYPE_INT8;
        for (n, v) in [
            ("FS_GCS_ENABLE", 0.0),
            ("FS_GCS_TIMEOUT", 5.0),
            ("FS_TIMEOUT", 1.5),
            ("FS_ACTION", 2.0),
        ] {
            c.on_value(0.1, 2, &value(n, v, i8));
        }
        let mut t = 0.0;
        while t < 10.0 {
            t += 0.1;
            for (id, _) in c.poll(t) {
                assert_eq!(id, 4, "vehicle 2 is done and left alone");
            }
        }
        let events = c.take_events();
        assert!(events.contains(&(0.1, 2, FailsafeEvent::Disabled("FS_GCS_ENABLE".into()))));
        assert!(events
            .iter()
            .any(|e| e.1 == 4 && matches!(&e.2, FailsafeEvent::NoAnswer(m) if m.len() == 5)));
        assert!(c.vehicles()[&2].set.is_empty());
    }

    #[test]
    fn px4_integers_come_bytewise() {
        let d = value(
            "NAV_DLL_ACT",
            f32::from_bits(2),
            MavParamType::MAV_PARAM_TYPE_INT32,
        );
        assert_eq!(decode_value(Autopilot::Px4, &d), 2.0);
        let d = value("COM_OF_LOSS_T", 1.0, MavParamType::MAV_PARAM_TYPE_REAL32);
        assert_eq!(decode_value(Autopilot::Px4, &d), 1.0);
        let d = value("FS_ACTION", 2.0, MavParamType::MAV_PARAM_TYPE_INT8);
        assert_eq!(decode_value(Autopilot::ArdupilotRover, &d), 2.0);
        // PX4's Hold for a lost Offboard link is set as an INT32's bits.
        match param_set(
            Autopilot::Px4,
            4,
            "COM_OBL_RC_ACT",
            5.0,
            MavParamType::MAV_PARAM_TYPE_INT32,
        ) {
            MavMessage::PARAM_SET(d) => assert_eq!(d.param_value.to_bits(), 5),
            other => panic!("{other:?}"),
        }
        assert_eq!(
            fix(Autopilot::Px4, "COM_OBL_RC_ACT", 0.0),
            Some((5.0, MavParamType::MAV_PARAM_TYPE_INT32))
        );
        assert_eq!(fix(Autopilot::ArdupilotRover, FS_GCS_ENABLE, 1.0), None);
        assert!("fix"
            .parse::<FailsafePolicy>()
            .unwrap_err()
            .contains("enable, check, off"));
    }
}
