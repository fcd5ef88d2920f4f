//! The ground station's view of each vehicle: its role, its link state, the frames of its
//! that were dropped and why, how far its telemetry lags its own clock, and its latest
//! telemetry ([`VehicleEntry`]).

use crate::external::{Gate, VEHICLE_CLOCK_DRIFT};
use nalgebra::Vector4;
use proto::contract::{StockStatus, VehicleStatus, VehicleTelemetry};
use proto::signing::Rejections;
use serde::Serialize;

/// Telemetry whose `time_boot_ms` advanced this much more than the station's clock since the
/// vehicle's last sample is refused as `future` [s]: a vehicle's clock does not run ahead, so
/// such a sample is forged, and taking it would make every genuine one after it look old.
pub const FUTURE_TELEMETRY: f64 = 1.0;

/// A stock firmware's positions that start again from an earlier clock within this long of
/// its heartbeat saying it rebooted are that reboot, not a second one [s]: ArduPilot Rover's
/// SITL has positions again 9 s after a boot.
pub const REBOOT_SEEN_FOR: f64 = 60.0;

/// A vehicle whose telemetry falls this far behind its own clock could not keep up [s].
pub const VEHICLE_LAG_LIMIT: f64 = 0.5;

/// What a vehicle is in the formation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The leader.
    Leader,
    /// Follower with this index in the scenario.
    Follower(usize),
}

/// Link state of one vehicle, as the status table shows it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkState {
    /// Nothing heard yet.
    Waiting,
    /// Heartbeats arriving.
    Up,
    /// Heartbeats stopped for longer than `lost_after`.
    Lost,
}

impl LinkState {
    /// Short name for tables and logs.
    pub fn name(self) -> &'static str {
        match self {
            LinkState::Waiting => "waiting",
            LinkState::Up => "up",
            LinkState::Lost => "lost",
        }
    }
}

/// Gate events of one vehicle are logged at most this often [s] ([`StationEvent::Gated`]).
pub const GATE_LOG_EVERY: f64 = 1.0;

/// How a vehicle's gate refusals are logged: the run of refusals it is in, when the last line
/// was written, and the refusals since then not logged.
#[derive(Debug, Clone, Copy)]
pub(crate) struct GateLog {
    pub(crate) gate: Option<Gate>,
    pub(crate) logged_at: f64,
    pub(crate) unlogged: u64,
}

impl Default for GateLog {
    fn default() -> Self {
        Self {
            gate: None,
            logged_at: f64::NEG_INFINITY,
            unlogged: 0,
        }
    }
}

/// Frames dropped on receipt, by reason. Kept per vehicle (by the system id the frame claims)
/// and once more for frames that name no vehicle of the scenario. Frames with a bad checksum
/// never get this far: the parser counts them per transport, since their system id byte
/// cannot be trusted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Drops {
    /// From a system id that is not in the scenario.
    pub unknown_id: u64,
    /// Refused by the signature check (unsigned, MAVLink 1, bad signature, replay, too old).
    #[serde(flatten)]
    pub signature: Rejections,
    /// A vehicle's id arriving over a transport that vehicle was not configured on.
    pub wrong_sender: u64,
    /// A vehicle's id arriving from a second address while its own was live (heard within
    /// [`proto::route::ROUTE_SILENCE`]): someone else speaking in its name.
    pub route_conflict: u64,
    /// Telemetry older than the newest sample already taken (for standard telemetry,
    /// [`crate::external`]: a time that went backwards).
    pub stale: u64,
    /// Payload does not decode.
    pub undecodable: u64,
    /// Telemetry dated more than [`FUTURE_TELEMETRY`] ahead of the vehicle's clock as its
    /// last sample showed it (standard telemetry: [`crate::external::FUTURE_LIMIT`] ahead of
    /// its arrival).
    pub future: u64,
    /// Standard telemetry whose position jumped ([`crate::external`], `teleport`).
    pub teleport: u64,
    /// Standard telemetry that repeated itself ([`crate::external`], `repeat`).
    pub repeat: u64,
    /// Standard telemetry with no position yet (GLOBAL_POSITION_INT at 0, 0).
    pub no_fix: u64,
}

impl Drops {
    /// Sum over every reason.
    pub fn total(&self) -> u64 {
        self.unknown_id
            + self.signature.total()
            + self.wrong_sender
            + self.route_conflict
            + self.stale
            + self.undecodable
            + self.future
            + self.teleport
            + self.repeat
            + self.no_fix
    }

    /// `reason=count` for every non-zero reason, for tables and logs.
    pub fn describe(&self) -> String {
        let all = [
            ("unknown_id", self.unknown_id),
            ("unsigned", self.signature.unsigned),
            ("mavlink1", self.signature.mavlink1),
            ("bad_signature", self.signature.bad_signature),
            ("replay", self.signature.replay),
            ("too_old", self.signature.too_old),
            ("wrong_sender", self.wrong_sender),
            ("route_conflict", self.route_conflict),
            ("stale", self.stale),
            ("undecodable", self.undecodable),
            ("future", self.future),
            ("teleport", self.teleport),
            ("repeat", self.repeat),
            ("no_fix", self.no_fix),
        ];
        let parts: Vec<String> = all
            .iter()
            .filter(|(_, n)| *n > 0)
            .map(|(k, n)| format!("{k}={n}"))
            .collect();
        if parts.is_empty() {
            "none".to_string()
        } else {
            parts.join(" ")
        }
    }
}

/// Everything the ground station knows about one vehicle.
#[derive(Debug, Clone)]
pub struct VehicleEntry {
    /// Its role.
    pub role: Role,
    /// When its last heartbeat arrived [s, station clock].
    pub last_heartbeat: Option<f64>,
    /// Mode, arming and controller state its last heartbeat reported.
    pub status: Option<VehicleStatus>,
    /// A stock autopilot's mode and arming, as its last heartbeat reported.
    pub stock: Option<StockStatus>,
    /// Newest complete telemetry and when it arrived.
    pub telemetry: Option<(f64, VehicleTelemetry)>,
    /// Latest measured round-trip delay [s] (TIMESYNC).
    pub rtt: Option<f64>,
    /// Sum of every round-trip measurement [s].
    pub rtt_sum: f64,
    /// Number of round-trip measurements.
    pub rtt_count: u64,
    /// Messages received from it in total.
    pub received: u64,
    /// Messages received in the last whole second (the rate).
    pub rate: f64,
    pub(crate) window_count: u64,
    pub(crate) window_start: f64,
    /// Times it came back after being lost.
    pub reconnects: u64,
    /// Times its route moved to a new address after the old one fell silent.
    pub route_moves: u64,
    /// Its heartbeat named another autopilot than its scenario does (reported once).
    pub wrong_autopilot: bool,
    /// Frames claiming its id that were dropped, by reason.
    pub drops: Drops,
    /// How late its telemetry comes against its own clock: a vehicle that cannot keep up.
    pub lag: TelemetryLag,
    pub(crate) state: LinkState,
    /// Whether its state is extrapolated along its turn ([`VehicleEntry::zeta_at`]).
    pub(crate) turning: bool,
    /// Its latest STATUSTEXT, with the station time it arrived (a long one whole, its chunks
    /// joined).
    pub last_text: Option<(f64, String)>,
    /// A STATUSTEXT whose chunks are still coming: its id and the text so far.
    pub(crate) text_chunks: Option<(u16, String)>,
    /// When its heartbeat last said it booted again (a stock firmware's reboot).
    pub rebooted_at: Option<f64>,
    /// What its SYS_STATUS says of its own pre-arm checks (`MAV_SYS_STATUS_PREARM_CHECK`
    /// healthy), once it reported the bit. ArduPilot can set it before arming passes, so the
    /// arming answer decides; this is shown next to it.
    pub prearm: Option<bool>,
}

/// `tel`'s zeta `age` seconds on, its velocity turning at `tel.turn_rate` (a constant turn
/// rate and speed, exact on a circle; a straight line at zero turn rate).
pub(crate) fn extrapolate(tel: &VehicleTelemetry, age: f64) -> Vector4<f64> {
    let [vx, vy] = tel.velocity;
    let a = tel.turn_rate * age;
    let (s, c) = a.sin_cos();
    // The integral over [0, age] of the rotation by turn_rate * tau: [[p, -q], [q, p]].
    let (p, q) = if a.abs() < 1e-9 {
        (age, 0.0)
    } else {
        (s / tel.turn_rate, (1.0 - c) / tel.turn_rate)
    };
    Vector4::new(
        tel.position[0] + p * vx - q * vy,
        tel.position[1] + q * vx + p * vy,
        c * vx - s * vy,
        s * vx + c * vy,
    )
}

/// How late a vehicle's telemetry arrives, measured against its own clock: `arrival -
/// time_boot_ms` is the clock offset plus the telemetry's lateness, so its excess over the
/// smallest value seen is how far the vehicle (its 1 kHz loop, or its link) has fallen behind
/// [s]. That smallest value follows a vehicle clock that runs slow: it may rise by up to
/// [`VEHICLE_CLOCK_DRIFT`] per second of the vehicle's clock, so a linear drift of the offset
/// is not counted as lag, while a stall (the offset jumping) is, and decays at that rate
/// afterwards. A clock that runs fast lowers the minimum at once. A restart of the vehicle
/// starts the measure again.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct TelemetryLag {
    /// Smallest `arrival - time_boot_ms` seen, risen with the drift allowance since, and the
    /// vehicle time it was at [s].
    #[serde(skip)]
    pub(crate) base: Option<(f64, f64)>,
    /// Lag of the latest sample [s].
    pub now: f64,
    /// Largest lag seen [s].
    pub max: f64,
}

impl TelemetryLag {
    pub(crate) fn observe(&mut self, arrival: f64, time_boot_ms: u32) {
        let vehicle = f64::from(time_boot_ms) * 1e-3;
        let seen = arrival - vehicle;
        let base = self.base.map_or(seen, |(b, at)| {
            (b + VEHICLE_CLOCK_DRIFT * (vehicle - at).max(0.0)).min(seen)
        });
        self.base = Some((base, vehicle));
        self.now = seen - base;
        self.max = self.max.max(self.now);
    }
}

impl VehicleEntry {
    pub(crate) fn new(role: Role) -> Self {
        Self {
            role,
            last_heartbeat: None,
            status: None,
            stock: None,
            telemetry: None,
            rtt: None,
            rtt_sum: 0.0,
            rtt_count: 0,
            received: 0,
            rate: 0.0,
            window_count: 0,
            window_start: 0.0,
            reconnects: 0,
            route_moves: 0,
            wrong_autopilot: false,
            lag: TelemetryLag::default(),
            drops: Drops::default(),
            state: LinkState::Waiting,
            turning: false,
            last_text: None,
            text_chunks: None,
            rebooted_at: None,
            prearm: None,
        }
    }

    /// Its link state.
    pub fn state(&self) -> LinkState {
        self.state
    }

    /// What its last heartbeat said, for status tables: ours in one word, a stock vehicle
    /// as `autopilot MODE armed|disarmed`, `-` before any.
    pub fn mode_label(&self) -> String {
        match (self.status, self.stock) {
            (Some(s), _) => s.label().to_string(),
            (None, Some(s)) => s.label(),
            (None, None) => "-".to_string(),
        }
    }

    /// A STATUSTEXT's text once it is whole: a text with id 0 at once, one in chunks (id
    /// non-zero) when its last chunk (shorter than the field) came. Control characters are
    /// spaces, so that a text is one line of the event log whatever the vehicle sends.
    pub(crate) fn take_text(&mut self, d: &proto::dialect::STATUSTEXT_DATA) -> Option<String> {
        let bytes: &[u8] = &d.text[..];
        let end = bytes.iter().position(|b| *b == 0).unwrap_or(bytes.len());
        let part: String = String::from_utf8_lossy(&bytes[..end])
            .chars()
            .map(|c| if c.is_control() { ' ' } else { c })
            .collect();
        if d.id == 0 {
            self.text_chunks = None;
            return Some(part.trim_end().to_string());
        }
        let mut text = match self.text_chunks.take() {
            Some((id, t)) if id == d.id => t,
            _ => String::new(),
        };
        // At most a few chunks: 50 characters each, MAVLink's own limit is 255 chunks.
        if text.len() < 50 * 8 {
            text.push_str(&part);
        }
        if end < bytes.len() {
            Some(text.trim_end().to_string())
        } else {
            self.text_chunks = Some((d.id, text));
            None
        }
    }

    /// Its zeta estimated at `now`: the last sample moved along its velocity for its age;
    /// on standard telemetry (dated when taken, [`crate::external`]) along the turn its
    /// samples report, so a turning vehicle's velocity is not held while its position moves
    /// on (see [`extrapolate`]).
    pub(crate) fn zeta_at(&self, now: f64) -> Option<Vector4<f64>> {
        let (rx, tel) = self.telemetry?;
        let age = (now - rx).max(0.0);
        if self.turning {
            return Some(extrapolate(&tel, age));
        }
        Some(Vector4::new(
            tel.position[0] + tel.velocity[0] * age,
            tel.position[1] + tel.velocity[1] * age,
            tel.velocity[0],
            tel.velocity[1],
        ))
    }
}
