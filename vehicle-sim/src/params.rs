//! The parameter protocol on the vehicle (PARAM_REQUEST_LIST, PARAM_REQUEST_READ, PARAM_SET,
//! PARAM_VALUE): the controller's gains and nominal parameters, the failsafe times and the
//! telemetry rate, read and tuned live by MAVProxy, QGroundControl or a MAVSDK program. Pure:
//! requests come in from [`crate::inbox`] with the runtime they act on; the messages to send
//! come back as values, framed by [`crate::node::VehicleNode`].
//!
//! Every value is MAV_PARAM_TYPE_REAL32, with a stable index (the order of [`PARAMS`]; new
//! ones are added only at the end). A PARAM_SET in range takes effect at the next control
//! step. As the MAVLink parameter protocol says, a set that is refused (out of range, NaN, not
//! REAL32) is answered with PARAM_VALUE carrying the unchanged value, plus PARAM_ERROR saying
//! why; a name or index that does not exist gets PARAM_ERROR (DOES_NOT_EXIST) alone, since no
//! value can be known (older implementations stay silent; both leave the requester to time
//! out, and this one also tells it why).
//!
//! A PARAM_REQUEST_LIST is answered one PARAM_VALUE per control step (so the 1 kHz loop never
//! sends a burst), at most [`MAX_LISTS`] lists in flight, one per requester: a request from a
//! requester whose list is still going out is coalesced into it, so a flood of requests sends
//! each value once.

use crate::bounds::{self, Range};
use crate::inbox::{ParamRequest, Peer};
use crate::runtime::{OutOfRange, VehicleRuntime};
use crate::streams::Streams;
use proto::dialect::{MavMessage, MavParamError, MavParamType, PARAM_ERROR_DATA, PARAM_VALUE_DATA};
use serde::Serialize;

/// One parameter: its name, meaning, unit and range (as docs/protocol.md lists them).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamInfo {
    /// Its MAVLink name (at most 16 characters).
    pub name: &'static str,
    /// What it sets.
    pub meaning: &'static str,
    /// The range a PARAM_SET must lie in (its unit too).
    pub range: Range,
}

/// Every parameter, by index.
pub const PARAMS: [ParamInfo; 11] = [
    ParamInfo {
        name: "STA_K1_1",
        meaning: "super-twisting gain k1, x axis (eq. 23)",
        range: bounds::GAIN,
    },
    ParamInfo {
        name: "STA_K1_2",
        meaning: "super-twisting gain k1, y axis (eq. 23)",
        range: bounds::GAIN,
    },
    ParamInfo {
        name: "STA_K2_1",
        meaning: "super-twisting gain k2, x axis (eq. 23)",
        range: bounds::GAIN,
    },
    ParamInfo {
        name: "STA_K2_2",
        meaning: "super-twisting gain k2, y axis (eq. 23)",
        range: bounds::GAIN,
    },
    ParamInfo {
        name: "STA_LAMBDA_1",
        meaning: "sliding gain lambda, x axis (eq. 21) [1/s]",
        range: bounds::GAIN,
    },
    ParamInfo {
        name: "STA_LAMBDA_2",
        meaning: "sliding gain lambda, y axis (eq. 21) [1/s]",
        range: bounds::GAIN,
    },
    ParamInfo {
        name: "NOM_MASS",
        meaning: "nominal mass m_hat (eq. 10)",
        range: bounds::MASS,
    },
    ParamInfo {
        name: "NOM_INERTIA",
        meaning: "nominal inertia I_hat (eq. 10)",
        range: bounds::INERTIA,
    },
    ParamInfo {
        name: "FS_COAST",
        meaning: "coast along the last setpoint once it is older than this (at most FS_HOLD)",
        range: bounds::FAILSAFE_TIME,
    },
    ParamInfo {
        name: "FS_HOLD",
        meaning: "brake and hold once the last setpoint is older than this (at least FS_COAST)",
        range: bounds::FAILSAFE_TIME,
    },
    ParamInfo {
        name: "TELEM_RATE",
        meaning: "rate of the four contract telemetry messages",
        range: bounds::TELEMETRY_RATE,
    },
];

/// Lists in flight at most; a request beyond is refused (counted), the requester retries.
pub const MAX_LISTS: usize = 8;

/// What the parameter protocol did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct ParamCounters {
    /// PARAM_VALUE messages sent (lists, reads and sets).
    pub values_sent: u64,
    /// PARAM_REQUEST_LIST taken (a list started).
    pub lists: u64,
    /// PARAM_REQUEST_LIST from a requester whose list was still going out: folded into it.
    pub lists_coalesced: u64,
    /// PARAM_REQUEST_LIST refused: [`MAX_LISTS`] lists already in flight.
    pub lists_refused: u64,
    /// PARAM_REQUEST_READ answered.
    pub reads: u64,
    /// PARAM_SET that changed a value (or set it to what it was).
    pub sets: u64,
    /// PARAM_SET refused: value NaN, infinite or out of range.
    pub refused_range: u64,
    /// PARAM_SET refused: not MAV_PARAM_TYPE_REAL32.
    pub refused_type: u64,
    /// PARAM_REQUEST_READ or PARAM_SET of a name or index that does not exist.
    pub unknown: u64,
}

/// The index of the parameter called `name`.
pub fn index_of(name: &str) -> Option<usize> {
    PARAMS.iter().position(|p| p.name == name)
}

/// The current value of parameter `index`.
pub fn value(rt: &VehicleRuntime, streams: &Streams, index: usize) -> f64 {
    let c = rt.controller();
    let cfg = rt.config();
    match index {
        0 => c.sta.gains.k1[0],
        1 => c.sta.gains.k1[1],
        2 => c.sta.gains.k2[0],
        3 => c.sta.gains.k2[1],
        4 => c.sliding.lambda.x,
        5 => c.sliding.lambda.y,
        6 => c.feedback.params.mass,
        7 => c.feedback.params.inertia,
        8 => cfg.coast_after,
        9 => cfg.hold_after,
        10 => streams.telemetry_rate(),
        _ => f64::NAN,
    }
}

/// Sets parameter `index` to `v` on the running vehicle, if `v` is in its range (and the
/// failsafe times stay ordered; TELEM_RATE goes to the streams, on their step grid). Nothing
/// changes on `Err`.
pub fn set(
    rt: &mut VehicleRuntime,
    streams: &mut Streams,
    index: usize,
    v: f64,
) -> Result<(), OutOfRange> {
    let info = PARAMS.get(index).ok_or(OutOfRange)?;
    info.range.check(v).map_err(|_| OutOfRange)?;
    let cfg = rt.config();
    let c = rt.controller_mut();
    match index {
        0 => c.sta.gains.k1[0] = v,
        1 => c.sta.gains.k1[1] = v,
        2 => c.sta.gains.k2[0] = v,
        3 => c.sta.gains.k2[1] = v,
        4 => c.sliding.lambda.x = v,
        5 => c.sliding.lambda.y = v,
        6 => c.feedback.params.mass = v,
        7 => c.feedback.params.inertia = v,
        8 => return rt.set_failsafe_times(v, cfg.hold_after),
        9 => return rt.set_failsafe_times(cfg.coast_after, v),
        10 => return streams.set_telemetry_rate(v).map_err(|_| OutOfRange),
        _ => return Err(OutOfRange),
    }
    Ok(())
}

/// The parameter server: lists in flight and the counters.
#[derive(Debug, Clone, Default)]
pub struct Params {
    /// Lists going out: who asked, and the next index to send.
    lists: Vec<(Peer, usize)>,
    /// What it did so far.
    pub counters: ParamCounters,
}

impl Params {
    /// A server with nothing in flight.
    pub fn new() -> Self {
        Self::default()
    }

    fn param_value(&mut self, rt: &VehicleRuntime, streams: &Streams, index: usize) -> MavMessage {
        self.counters.values_sent += 1;
        MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: value(rt, streams, index) as f32,
            param_count: PARAMS.len() as u16,
            param_index: index as u16,
            param_id: PARAMS[index].name.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        })
    }

    fn error(from: Peer, name: &str, index: i16, error: MavParamError) -> MavMessage {
        MavMessage::PARAM_ERROR(PARAM_ERROR_DATA {
            param_index: index,
            target_system: from.system,
            target_component: from.component,
            param_id: name.into(),
            error,
        })
    }

    /// A read or set of a name or index that does not exist: counted, answered by PARAM_ERROR
    /// alone.
    fn unknown(&mut self, from: Peer, name: &str, index: i16) -> Vec<MavMessage> {
        self.counters.unknown += 1;
        let error = MavParamError::MAV_PARAM_ERROR_DOES_NOT_EXIST;
        vec![Self::error(from, name, index, error)]
    }

    /// Takes one request from `from`; returns what to send at once (a list goes out later,
    /// from [`Params::poll`]).
    pub fn handle(
        &mut self,
        rt: &mut VehicleRuntime,
        streams: &mut Streams,
        from: Peer,
        request: ParamRequest,
    ) -> Vec<MavMessage> {
        match request {
            ParamRequest::List => {
                if self.lists.iter().any(|(p, _)| *p == from) {
                    self.counters.lists_coalesced += 1;
                } else if self.lists.len() >= MAX_LISTS {
                    self.counters.lists_refused += 1;
                } else {
                    self.counters.lists += 1;
                    self.lists.push((from, 0));
                }
                Vec::new()
            }
            ParamRequest::Read { name, index } => {
                let found = if index >= 0 {
                    Some(index as usize).filter(|&i| i < PARAMS.len())
                } else {
                    index_of(&name)
                };
                match found {
                    Some(i) => {
                        self.counters.reads += 1;
                        vec![self.param_value(rt, streams, i)]
                    }
                    None => self.unknown(from, &name, index),
                }
            }
            ParamRequest::Set { name, value, kind } => {
                let Some(i) = index_of(&name) else {
                    return self.unknown(from, &name, -1);
                };
                let refusal = if kind != MavParamType::MAV_PARAM_TYPE_REAL32 {
                    self.counters.refused_type += 1;
                    Some(MavParamError::MAV_PARAM_ERROR_TYPE_MISMATCH)
                } else if set(rt, streams, i, f64::from(value)).is_err() {
                    self.counters.refused_range += 1;
                    Some(MavParamError::MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE)
                } else {
                    self.counters.sets += 1;
                    None
                };
                let mut out = vec![self.param_value(rt, streams, i)];
                if let Some(e) = refusal {
                    out.push(Self::error(from, &name, i as i16, e));
                }
                out
            }
        }
    }

    /// The list values due this step: one per list in flight.
    pub fn poll(&mut self, rt: &VehicleRuntime, streams: &Streams) -> Vec<MavMessage> {
        if self.lists.is_empty() {
            return Vec::new();
        }
        let mut out = Vec::with_capacity(self.lists.len());
        let mut lists = std::mem::take(&mut self.lists);
        for (_, next) in &mut lists {
            out.push(self.param_value(rt, streams, *next));
            *next += 1;
        }
        lists.retain(|(_, next)| *next < PARAMS.len());
        self.lists = lists;
        out
    }
}

#[cfg(test)]
mod tests;
