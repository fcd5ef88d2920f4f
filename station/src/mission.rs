//! The MAVLink mission protocol, client side, as a pure core: uploads a list of items of one
//! mission type (`MISSION`, `FENCE`) to a vehicle, and sequences an external leader's mission
//! (upload, AUTO, arm).
//!
//! Upload (mavlink.io, "Mission Protocol", upload): the ground station sends `MISSION_COUNT`
//! (count, `mission_type`); the vehicle asks for each item with `MISSION_REQUEST_INT` (or the
//! deprecated `MISSION_REQUEST`, answered alike) and gets it as `MISSION_ITEM_INT`; after the
//! last one it answers `MISSION_ACK` with `MAV_MISSION_ACCEPTED`, or with the error that ends
//! the upload (`MAV_MISSION_NO_SPACE`, `INVALID_SEQUENCE`, `DENIED`, ...; reported by name).
//! The vehicle drives the transfer once it has begun (it asks again for an item that got
//! lost); the ground station's part is the time-outs: with no answer within [`retry`] of its
//! last message it sends that message again (`MISSION_COUNT` before the first request, the
//! last item asked for after it), at most [`MAX_TRIES`] times in a row, then gives the upload
//! up as timed out. Any request for an item in range is answered, in any order, as often as
//! asked.
//!
//! An external leader's mission ([`LeaderAuto`]): the upload of type MISSION (item 0 the home,
//! item 1 `MAV_CMD_DO_CHANGE_SPEED` to the mission's speed, then its waypoints), then
//! `MAV_CMD_DO_SET_MODE` AUTO (ArduPilot Rover custom mode 10), then arm. ArduPilot refuses to
//! arm until its EKF is up (`MAV_RESULT_FAILED` for some 45 s after a cold boot): a "not now"
//! answer is tried again every [`crate::commander::PREARM_RETRY`] until the arming timeout,
//! as the commander does for followers. The leader is done when its heartbeat shows it armed
//! in AUTO.
//!
//! Time: `now` is seconds on the ground station's clock. Nothing here reads a clock.

use crate::plan::Mission;
use proto::contract::VEHICLE_COMPONENT_ID;
use proto::dialect::{
    MavCmd, MavFrame, MavMissionResult, MavMissionType, MavModeFlag, MavResult, MISSION_COUNT_DATA,
    MISSION_ITEM_INT_DATA,
};
use proto::rover::Home;
use proto::MavMessage;
use serde::Serialize;

/// Tries of one step (the count, an item) without an answer before the upload is given up.
pub const MAX_TRIES: u32 = 5;

/// How long an answer may take before the ground station sends its message again [s]:
/// QGroundControl's 1.5 s plus the round trip of a link that delays by `delay`.
pub fn retry(delay: f64) -> f64 {
    1.5 + 2.0 * delay.max(0.0)
}

/// A mission type's name.
pub fn type_name(t: MavMissionType) -> &'static str {
    match t {
        MavMissionType::MAV_MISSION_TYPE_MISSION => "mission",
        MavMissionType::MAV_MISSION_TYPE_FENCE => "fence",
        MavMissionType::MAV_MISSION_TYPE_RALLY => "rally",
        MavMissionType::MAV_MISSION_TYPE_ALL => "all",
    }
}

/// A MISSION_ACK result by name, without its `MAV_MISSION_` prefix (`ACCEPTED`, `NO_SPACE`).
pub fn result_name(r: MavMissionResult) -> &'static str {
    use MavMissionResult as R;
    match r {
        R::MAV_MISSION_ACCEPTED => "ACCEPTED",
        R::MAV_MISSION_ERROR => "ERROR",
        R::MAV_MISSION_UNSUPPORTED_FRAME => "UNSUPPORTED_FRAME",
        R::MAV_MISSION_UNSUPPORTED => "UNSUPPORTED",
        R::MAV_MISSION_NO_SPACE => "NO_SPACE",
        R::MAV_MISSION_INVALID => "INVALID",
        R::MAV_MISSION_INVALID_PARAM1 => "INVALID_PARAM1",
        R::MAV_MISSION_INVALID_PARAM2 => "INVALID_PARAM2",
        R::MAV_MISSION_INVALID_PARAM3 => "INVALID_PARAM3",
        R::MAV_MISSION_INVALID_PARAM4 => "INVALID_PARAM4",
        R::MAV_MISSION_INVALID_PARAM5_X => "INVALID_PARAM5_X",
        R::MAV_MISSION_INVALID_PARAM6_Y => "INVALID_PARAM6_Y",
        R::MAV_MISSION_INVALID_PARAM7 => "INVALID_PARAM7",
        R::MAV_MISSION_INVALID_SEQUENCE => "INVALID_SEQUENCE",
        R::MAV_MISSION_DENIED => "DENIED",
        R::MAV_MISSION_OPERATION_CANCELLED => "OPERATION_CANCELLED",
    }
}

/// An item before it is addressed: its command, frame, params 1-4, latitude and longitude
/// [deg], altitude [m].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Item {
    /// The command.
    pub command: MavCmd,
    /// The frame.
    pub frame: MavFrame,
    /// param1 to param4.
    pub params: [f32; 4],
    /// Latitude [deg] (x).
    pub lat: f64,
    /// Longitude [deg] (y).
    pub lon: f64,
    /// Altitude [m] (z).
    pub alt: f32,
}

/// The file's frame in MISSION_ITEM_INT's terms: the `_INT` frames (deprecated there) as
/// their plain forms.
fn frame_of(frame: u8) -> MavFrame {
    match frame {
        3 | 6 => MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
        10 | 11 => MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT,
        _ => MavFrame::MAV_FRAME_GLOBAL,
    }
}

/// An external leader's mission as uploaded: item 0 the home (ArduPilot keeps its own there),
/// item 1 `DO_CHANGE_SPEED` (param1 1, ground speed; param2 the speed; param3 -1, throttle
/// unchanged), then the waypoints as the file gives them.
pub fn mission_items(mission: &Mission, speed: f64, home: &Home) -> Vec<Item> {
    let mut items = vec![
        Item {
            command: MavCmd::MAV_CMD_NAV_WAYPOINT,
            frame: MavFrame::MAV_FRAME_GLOBAL,
            params: [0.0; 4],
            lat: home.lat(),
            lon: home.lon(),
            alt: home.alt() as f32,
        },
        Item {
            command: MavCmd::MAV_CMD_DO_CHANGE_SPEED,
            frame: MavFrame::MAV_FRAME_MISSION,
            params: [1.0, speed as f32, -1.0, 0.0],
            lat: 0.0,
            lon: 0.0,
            alt: 0.0,
        },
    ];
    items.extend(mission.waypoints.iter().map(|w| Item {
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        frame: frame_of(w.frame),
        params: [0.0; 4],
        lat: w.lat,
        lon: w.lon,
        alt: w.alt as f32,
    }));
    items
}

/// A fence polygon as uploaded (mission type FENCE): one
/// `MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION` (5001) per vertex, param1 the vertex count.
pub fn fence_items(vertices: &[(f64, f64)]) -> Vec<Item> {
    vertices
        .iter()
        .map(|&(lat, lon)| Item {
            command: MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
            frame: MavFrame::MAV_FRAME_GLOBAL,
            params: [vertices.len() as f32, 0.0, 0.0, 0.0],
            lat,
            lon,
            alt: 0.0,
        })
        .collect()
}

/// Where an upload stands.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum UploadState {
    /// Not begun.
    Idle,
    /// `MISSION_COUNT` sent; waiting for the first request.
    Counting,
    /// Items asked for and sent; waiting for the next request or the ACK.
    Sending,
    /// Acknowledged `ACCEPTED`.
    Accepted,
    /// Acknowledged with this error (by name).
    Refused(&'static str),
    /// [`MAX_TRIES`] tries of one step went unanswered.
    TimedOut,
}

/// Something an upload wants logged.
#[derive(Debug, Clone, PartialEq)]
pub enum UploadEvent {
    /// Begun: this many items of this type.
    Started(MavMissionType, u16),
    /// Acknowledged ACCEPTED, after this many items were sent (re-sends included).
    Accepted(MavMissionType, u16, u32),
    /// Acknowledged with this error.
    Refused(MavMissionType, &'static str),
    /// Given up: no answer to the count (None) or after this item was sent.
    TimedOut(MavMissionType, Option<u16>),
}

/// One upload of items of one mission type to one vehicle.
#[derive(Debug, Clone)]
pub struct Upload {
    target: u8,
    mission_type: MavMissionType,
    items: Vec<Item>,
    /// Where it stands.
    pub state: UploadState,
    retry: f64,
    /// When the last message is sent again.
    next_try: Option<f64>,
    /// Tries of the current step.
    tries: u32,
    /// The last item asked for (None: the count).
    last: Option<u16>,
    /// Items sent, re-sends included.
    pub sent_items: u32,
    /// Station time it was begun and ended [s].
    pub started_at: Option<f64>,
    /// Station time it ended [s].
    pub ended_at: Option<f64>,
    events: Vec<(f64, UploadEvent)>,
}

impl Upload {
    /// An upload of `items` (at most 65 535) of `mission_type` to `target`, whose link
    /// delays by `delay` [s].
    pub fn new(target: u8, mission_type: MavMissionType, items: Vec<Item>, delay: f64) -> Self {
        assert!(items.len() <= usize::from(u16::MAX), "too many items");
        Self {
            target,
            mission_type,
            items,
            state: UploadState::Idle,
            retry: retry(delay),
            next_try: None,
            tries: 0,
            last: None,
            sent_items: 0,
            started_at: None,
            ended_at: None,
            events: Vec::new(),
        }
    }

    /// Its mission type.
    pub fn mission_type(&self) -> MavMissionType {
        self.mission_type
    }

    /// Done, one way or the other.
    pub fn ended(&self) -> bool {
        !matches!(
            self.state,
            UploadState::Idle | UploadState::Counting | UploadState::Sending
        )
    }

    /// Begins (or begins again, from the count) at `now`.
    pub fn start(&mut self, now: f64) {
        self.state = UploadState::Counting;
        self.tries = 0;
        self.last = None;
        self.started_at = Some(now);
        self.ended_at = None;
        self.next_try = Some(now);
        self.events.push((
            now,
            UploadEvent::Started(self.mission_type, self.items.len() as u16),
        ));
    }

    /// Station time of its next re-send (infinity if none).
    pub fn next_deadline(&self) -> f64 {
        self.next_try.unwrap_or(f64::INFINITY)
    }

    fn count(&self) -> MavMessage {
        MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: self.items.len() as u16,
            target_system: self.target,
            target_component: VEHICLE_COMPONENT_ID,
            mission_type: self.mission_type,
            opaque_id: 0,
        })
    }

    fn item(&self, seq: u16) -> MavMessage {
        let i = self.items[usize::from(seq)];
        MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
            param1: i.params[0],
            param2: i.params[1],
            param3: i.params[2],
            param4: i.params[3],
            x: (i.lat * 1e7).round() as i32,
            y: (i.lon * 1e7).round() as i32,
            z: i.alt,
            seq,
            command: i.command,
            target_system: self.target,
            target_component: VEHICLE_COMPONENT_ID,
            frame: i.frame,
            current: 0,
            autocontinue: 1,
            mission_type: self.mission_type,
        })
    }

    /// What is due at `now`: the count or the last item again when its answer is late, or
    /// nothing; gives up after [`MAX_TRIES`].
    pub fn poll(&mut self, now: f64) -> Vec<MavMessage> {
        if self.ended() || !self.next_try.is_some_and(|t| t <= now) {
            return Vec::new();
        }
        if self.tries >= MAX_TRIES {
            self.state = UploadState::TimedOut;
            self.next_try = None;
            self.ended_at = Some(now);
            self.events
                .push((now, UploadEvent::TimedOut(self.mission_type, self.last)));
            return Vec::new();
        }
        self.tries += 1;
        self.next_try = Some(now + self.retry);
        match self.last {
            None => vec![self.count()],
            Some(seq) => {
                self.sent_items += 1;
                vec![self.item(seq)]
            }
        }
    }

    /// A request for item `seq` of `mission_type` (MISSION_REQUEST_INT or MISSION_REQUEST):
    /// the item, if it is one of this upload's.
    pub fn on_request(
        &mut self,
        now: f64,
        mission_type: MavMissionType,
        seq: u16,
    ) -> Vec<MavMessage> {
        let asking = matches!(self.state, UploadState::Counting | UploadState::Sending);
        if !asking || mission_type != self.mission_type || usize::from(seq) >= self.items.len() {
            return Vec::new();
        }
        self.state = UploadState::Sending;
        if self.last != Some(seq) {
            self.tries = 0;
        }
        self.tries += 1;
        self.last = Some(seq);
        self.next_try = Some(now + self.retry);
        self.sent_items += 1;
        vec![self.item(seq)]
    }

    /// A MISSION_ACK of `mission_type`: the end of the upload, accepted or refused.
    pub fn on_ack(&mut self, now: f64, mission_type: MavMissionType, result: MavMissionResult) {
        let asking = matches!(self.state, UploadState::Counting | UploadState::Sending);
        if !asking || mission_type != self.mission_type {
            return;
        }
        // An ACCEPTED before every item was asked for is the answer to another upload of
        // this type (another tool's): only a count of zero ends at once.
        let complete = self.items.is_empty()
            || self
                .last
                .is_some_and(|s| usize::from(s) + 1 == self.items.len());
        if result == MavMissionResult::MAV_MISSION_ACCEPTED && !complete {
            return;
        }
        self.next_try = None;
        self.ended_at = Some(now);
        if result == MavMissionResult::MAV_MISSION_ACCEPTED {
            self.state = UploadState::Accepted;
            self.events.push((
                now,
                UploadEvent::Accepted(self.mission_type, self.items.len() as u16, self.sent_items),
            ));
        } else {
            let name = result_name(result);
            self.state = UploadState::Refused(name);
            self.events
                .push((now, UploadEvent::Refused(self.mission_type, name)));
        }
    }

    /// Takes in a message from its vehicle; returns what to send back. The deprecated
    /// MISSION_REQUEST is answered as MISSION_REQUEST_INT, as its definition asks.
    #[allow(deprecated)]
    pub fn on_message(&mut self, now: f64, msg: &MavMessage) -> Vec<MavMessage> {
        match msg {
            MavMessage::MISSION_REQUEST_INT(r) => self.on_request(now, r.mission_type, r.seq),
            MavMessage::MISSION_REQUEST(r) => self.on_request(now, r.mission_type, r.seq),
            MavMessage::MISSION_ACK(a) => {
                self.on_ack(now, a.mission_type, a.mavtype);
                Vec::new()
            }
            _ => Vec::new(),
        }
    }

    /// Events since the last call.
    pub fn take_events(&mut self) -> Vec<(f64, UploadEvent)> {
        std::mem::take(&mut self.events)
    }
}

/// ArduPilot Rover's AUTO as `MAV_CMD_DO_SET_MODE` (param1 custom mode enabled, param2 10).
pub fn auto_command(target: u8, confirmation: u8) -> MavMessage {
    crate::order::command_long(
        target,
        MavCmd::MAV_CMD_DO_SET_MODE,
        [
            MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32,
            proto::autopilot::ardupilot_rover::AUTO as f32,
            0.0,
        ],
        confirmation,
    )
}

/// `MAV_CMD_COMPONENT_ARM_DISARM` 1, as the commander arms.
pub fn arm_command(target: u8, confirmation: u8) -> MavMessage {
    crate::order::Order::Arm.command(
        proto::autopilot::Autopilot::ArdupilotRover,
        target,
        confirmation,
    )
}

/// Where an external leader's mission stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LeaderPhase {
    /// No heartbeat of it yet (or it is still booting).
    Waiting,
    /// Its mission is being uploaded.
    Uploading,
    /// AUTO asked for until its heartbeat shows it (again, if the firmware left it before
    /// it was armed).
    Auto,
    /// In AUTO; arming asked for until its heartbeat shows it armed.
    Arming,
    /// Its heartbeat shows it armed in AUTO: it drives the mission.
    Driving,
    /// The upload failed, a command was refused, or it was not armed in AUTO within the
    /// arming timeout: not tried again.
    Failed,
}

/// Something the leader's mission wants logged.
#[derive(Debug, Clone, PartialEq)]
pub enum LeaderEvent {
    /// The upload's own events.
    Upload(UploadEvent),
    /// A command was answered (which: `AUTO` or `arm`; the MAV_RESULT by name); a repeated
    /// answer is logged once.
    Answer(&'static str, &'static str),
    /// Its heartbeat left AUTO before it was armed (the firmware's `INITIAL_MODE` once
    /// booted, an RC switch): AUTO is asked again.
    ModeLost(u32),
    /// Armed in AUTO, this long after the upload began [s].
    Driving(f64),
    /// Given up, why.
    Failed(String),
}

/// An external leader's mission: upload, AUTO, arm ([module docs](self)).
#[derive(Debug, Clone)]
pub struct LeaderAuto {
    target: u8,
    /// Where it stands.
    pub phase: LeaderPhase,
    /// The upload.
    pub upload: Upload,
    retry: f64,
    arm_timeout: f64,
    next_try: Option<f64>,
    attempts: u32,
    /// When the upload was accepted: AUTO and arming are tried for the arming timeout from
    /// then [s].
    accepted_at: Option<f64>,
    /// The last answer logged (which command, result): a repeated one is not logged again.
    last_answer: Option<(&'static str, &'static str)>,
    /// A heartbeat of it came.
    heard: bool,
    events: Vec<(f64, LeaderEvent)>,
}

impl LeaderAuto {
    /// The mission `items` for the leader `target`, AUTO and arming tried for up to
    /// `arm_timeout` [s] once the upload is accepted.
    pub fn new(target: u8, items: Vec<Item>, arm_timeout: f64) -> Self {
        Self {
            target,
            phase: LeaderPhase::Waiting,
            upload: Upload::new(target, MavMissionType::MAV_MISSION_TYPE_MISSION, items, 0.0),
            retry: crate::commander::retry_period(0.0),
            arm_timeout,
            next_try: None,
            attempts: 0,
            accepted_at: None,
            last_answer: None,
            heard: false,
            events: Vec::new(),
        }
    }

    fn enter(&mut self, now: f64, phase: LeaderPhase) {
        self.phase = phase;
        self.attempts = 0;
        self.next_try = Some(now);
    }

    /// Its heartbeat: ArduPilot Rover's custom mode, armed, still booting.
    pub fn on_heartbeat(&mut self, now: f64, custom_mode: u32, armed: bool, booting: bool) {
        self.heard = true;
        let auto = custom_mode == proto::autopilot::ardupilot_rover::AUTO;
        match self.phase {
            LeaderPhase::Waiting if !booting => {
                self.phase = LeaderPhase::Uploading;
                self.upload.start(now);
            }
            LeaderPhase::Auto | LeaderPhase::Arming if auto && armed => {
                self.phase = LeaderPhase::Driving;
                self.next_try = None;
                let since = self.upload.started_at.unwrap_or(now);
                self.events.push((now, LeaderEvent::Driving(now - since)));
            }
            LeaderPhase::Auto if auto => self.enter(now, LeaderPhase::Arming),
            LeaderPhase::Arming if !auto && !booting => {
                self.events.push((now, LeaderEvent::ModeLost(custom_mode)));
                self.enter(now, LeaderPhase::Auto);
            }
            _ => {}
        }
    }

    fn fail(&mut self, now: f64, why: String) {
        self.phase = LeaderPhase::Failed;
        self.next_try = None;
        self.events.push((now, LeaderEvent::Failed(why)));
    }

    /// A COMMAND_ACK from the leader. ACCEPTED waits for the heartbeat to show it; FAILED
    /// and TEMPORARILY_REJECTED ("not now": no position yet, the arming checks) are tried
    /// again every [`crate::commander::PREARM_RETRY`]; anything else ends it.
    pub fn on_ack(&mut self, now: f64, command: MavCmd, result: MavResult) {
        let (which, phase) = match command {
            MavCmd::MAV_CMD_DO_SET_MODE => ("AUTO", LeaderPhase::Auto),
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => ("arm", LeaderPhase::Arming),
            _ => return,
        };
        if self.phase != phase {
            return;
        }
        let name = crate::commander::result_name(result);
        if self.last_answer != Some((which, name)) {
            self.last_answer = Some((which, name));
            self.events.push((now, LeaderEvent::Answer(which, name)));
        }
        match result {
            MavResult::MAV_RESULT_ACCEPTED => {}
            MavResult::MAV_RESULT_FAILED | MavResult::MAV_RESULT_TEMPORARILY_REJECTED => {
                self.next_try = Some(now + self.retry.max(crate::commander::PREARM_RETRY));
            }
            _ => self.fail(now, format!("{which} refused: {name}")),
        }
    }

    /// Takes in a mission-protocol message from the leader; returns what to send back.
    pub fn on_message(&mut self, now: f64, msg: &MavMessage) -> Vec<MavMessage> {
        if self.phase != LeaderPhase::Uploading {
            return Vec::new();
        }
        let out = self.upload.on_message(now, msg);
        self.after_upload(now);
        out
    }

    fn after_upload(&mut self, now: f64) {
        for (at, e) in self.upload.take_events() {
            self.events.push((at, LeaderEvent::Upload(e)));
        }
        match &self.upload.state {
            UploadState::Accepted => {
                self.accepted_at = Some(now);
                self.enter(now, LeaderPhase::Auto);
            }
            UploadState::Refused(r) => {
                self.fail(now, format!("the mission upload was refused: {r}"))
            }
            UploadState::TimedOut => {
                self.fail(now, "the mission upload went unanswered".to_string())
            }
            _ => {}
        }
    }

    /// What is due at `now`.
    pub fn poll(&mut self, now: f64) -> Vec<MavMessage> {
        match self.phase {
            LeaderPhase::Uploading => {
                let out = self.upload.poll(now);
                self.after_upload(now);
                out
            }
            LeaderPhase::Auto | LeaderPhase::Arming => {
                let since = self.accepted_at.unwrap_or(now);
                if now - since >= self.arm_timeout {
                    let last = self
                        .last_answer
                        .map_or("no answer".to_string(), |(w, r)| format!("{w}: {r}"));
                    self.fail(
                        now,
                        format!(
                            "not armed in AUTO {:.0} s after the upload (last: {last})",
                            now - since
                        ),
                    );
                    return Vec::new();
                }
                if !crate::commander::due(&mut self.next_try, now, self.retry) {
                    return Vec::new();
                }
                let confirmation = crate::commander::count_try(&mut self.attempts);
                if self.phase == LeaderPhase::Auto {
                    vec![auto_command(self.target, confirmation)]
                } else {
                    vec![arm_command(self.target, confirmation)]
                }
            }
            _ => Vec::new(),
        }
    }

    /// Station time by which [`LeaderAuto::poll`] must be called again.
    pub fn next_deadline(&self) -> f64 {
        match self.phase {
            LeaderPhase::Uploading => self.upload.next_deadline(),
            LeaderPhase::Auto | LeaderPhase::Arming => {
                let end = self
                    .accepted_at
                    .map_or(f64::INFINITY, |a| a + self.arm_timeout);
                self.next_try.unwrap_or(f64::INFINITY).min(end)
            }
            _ => f64::INFINITY,
        }
    }

    /// Events since the last call.
    pub fn take_events(&mut self) -> Vec<(f64, LeaderEvent)> {
        std::mem::take(&mut self.events)
    }
}

/// The parameters that make ArduPilot Rover keep to an uploaded polygon fence, in the order
/// they are set, for a fence of `margin` [m]: `FENCE_TYPE` 4 (the polygon bit alone),
/// `FENCE_ACTION` 2 (Hold), `FENCE_MARGIN`, then `FENCE_ENABLE` 1 once the rest holds.
pub fn fence_params(margin: f64) -> Vec<(&'static str, f64, proto::dialect::MavParamType)> {
    use proto::dialect::MavParamType as T;
    vec![
        ("FENCE_TYPE", 4.0, T::MAV_PARAM_TYPE_INT8),
        ("FENCE_ACTION", 2.0, T::MAV_PARAM_TYPE_INT8),
        ("FENCE_MARGIN", margin, T::MAV_PARAM_TYPE_REAL32),
        ("FENCE_ENABLE", 1.0, T::MAV_PARAM_TYPE_INT8),
    ]
}

/// Where a follower's fence stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FencePhase {
    /// No heartbeat yet (or still booting).
    Waiting,
    /// The polygon is being uploaded (mission type FENCE).
    Uploading,
    /// The parameters are being set, each confirmed by the PARAM_VALUE echo.
    Enabling,
    /// Uploaded and enabled.
    Enabled,
    /// The upload or a parameter failed: reported, the follower is armed without it.
    Failed,
}

/// Something a follower's fence wants logged.
#[derive(Debug, Clone, PartialEq)]
pub enum FenceEvent {
    /// The upload's own events.
    Upload(UploadEvent),
    /// A parameter was set and echoed (name, value).
    Set(&'static str, f64),
    /// Uploaded and enabled.
    Enabled,
    /// Given up, why.
    Failed(String),
}

/// The scenario's fence on one ArduPilot follower: the polygon uploaded, then enabled by
/// PARAM_SET, before it is armed.
#[derive(Debug, Clone)]
pub struct FenceSetup {
    target: u8,
    /// Where it stands.
    pub phase: FencePhase,
    /// The upload.
    pub upload: Upload,
    params: Vec<(&'static str, f64, proto::dialect::MavParamType)>,
    /// The parameter being set (index into `params`).
    next_param: usize,
    retry: f64,
    next_try: Option<f64>,
    tries: u32,
    /// A heartbeat of it came.
    heard: bool,
    events: Vec<(f64, FenceEvent)>,
}

impl FenceSetup {
    /// The fence of `vertices` (lat, lon) and `margin` [m] for follower `target`, whose link
    /// delays by `delay` [s].
    pub fn new(target: u8, vertices: &[(f64, f64)], margin: f64, delay: f64) -> Self {
        Self {
            target,
            phase: FencePhase::Waiting,
            upload: Upload::new(
                target,
                MavMissionType::MAV_MISSION_TYPE_FENCE,
                fence_items(vertices),
                delay,
            ),
            params: fence_params(margin),
            next_param: 0,
            retry: retry(delay),
            next_try: None,
            tries: 0,
            heard: false,
            events: Vec::new(),
        }
    }

    /// Done, one way or the other.
    pub fn settled(&self) -> bool {
        matches!(self.phase, FencePhase::Enabled | FencePhase::Failed)
    }

    /// Its heartbeat: begins once it is booted.
    pub fn on_heartbeat(&mut self, now: f64, booting: bool) {
        self.heard = true;
        if self.phase == FencePhase::Waiting && !booting {
            self.phase = FencePhase::Uploading;
            self.upload.start(now);
        }
    }

    fn fail(&mut self, now: f64, why: String) {
        self.phase = FencePhase::Failed;
        self.next_try = None;
        self.events.push((now, FenceEvent::Failed(why)));
    }

    fn after_upload(&mut self, now: f64) {
        for (at, e) in self.upload.take_events() {
            self.events.push((at, FenceEvent::Upload(e)));
        }
        match &self.upload.state {
            UploadState::Accepted if self.phase == FencePhase::Uploading => {
                self.phase = FencePhase::Enabling;
                self.tries = 0;
                self.next_try = Some(now);
            }
            UploadState::Refused(r) => self.fail(now, format!("the fence upload was refused: {r}")),
            UploadState::TimedOut => self.fail(now, "the fence upload went unanswered".into()),
            _ => {}
        }
    }

    /// A mission-protocol message or a PARAM_VALUE from it; returns what to send back.
    pub fn on_message(&mut self, now: f64, msg: &MavMessage) -> Vec<MavMessage> {
        match (self.phase, msg) {
            (FencePhase::Uploading, _) => {
                let out = self.upload.on_message(now, msg);
                self.after_upload(now);
                out
            }
            (FencePhase::Enabling, MavMessage::PARAM_VALUE(v)) => {
                let (name, value, _) = self.params[self.next_param];
                let id: Vec<u8> = v.param_id.iter().copied().take_while(|b| *b != 0).collect();
                if id != name.as_bytes() {
                    return Vec::new();
                }
                if (f64::from(v.param_value) - value).abs() > 1e-3 * value.abs().max(1.0) {
                    // The echo of an earlier value: the set is sent again at its retry.
                    return Vec::new();
                }
                self.events.push((now, FenceEvent::Set(name, value)));
                self.next_param += 1;
                self.tries = 0;
                if self.next_param == self.params.len() {
                    self.phase = FencePhase::Enabled;
                    self.next_try = None;
                    self.events.push((now, FenceEvent::Enabled));
                } else {
                    self.next_try = Some(now);
                }
                Vec::new()
            }
            _ => Vec::new(),
        }
    }

    /// What is due at `now`.
    pub fn poll(&mut self, now: f64) -> Vec<MavMessage> {
        match self.phase {
            FencePhase::Uploading => {
                let out = self.upload.poll(now);
                self.after_upload(now);
                out
            }
            FencePhase::Enabling => {
                if !self.next_try.is_some_and(|t| t <= now) {
                    return Vec::new();
                }
                let (name, value, ty) = self.params[self.next_param];
                if self.tries >= MAX_TRIES {
                    self.fail(now, format!("{name} = {value} was not confirmed"));
                    return Vec::new();
                }
                self.tries += 1;
                self.next_try = Some(now + self.retry);
                vec![crate::failsafe::param_set(
                    proto::autopilot::Autopilot::ArdupilotRover,
                    self.target,
                    name,
                    value,
                    ty,
                )]
            }
            _ => Vec::new(),
        }
    }

    /// Station time by which [`FenceSetup::poll`] must be called again.
    pub fn next_deadline(&self) -> f64 {
        match self.phase {
            FencePhase::Uploading => self.upload.next_deadline(),
            FencePhase::Enabling => self.next_try.unwrap_or(f64::INFINITY),
            _ => f64::INFINITY,
        }
    }

    /// Events since the last call.
    pub fn take_events(&mut self) -> Vec<(f64, FenceEvent)> {
        std::mem::take(&mut self.events)
    }
}

/// The ground station's mission work, by vehicle: the external leader's mission
/// ([`LeaderAuto`]) and the scenario's fence on each ArduPilot follower ([`FenceSetup`]), fed
/// by [`crate::ground::GroundStation`] (heartbeats, COMMAND_ACKs and the
/// mission protocol's messages addressed to it) and polled with it.
#[derive(Debug, Clone, Default)]
pub struct Missions {
    station_id: u8,
    leader: Option<(u8, LeaderAuto)>,
    /// Each ArduPilot follower's fence, and whether its heartbeats have been handed to the
    /// commander since it settled (until then it is not armed).
    fences: std::collections::BTreeMap<u8, (FenceSetup, bool)>,
    /// Answers to requests, sent at the next poll.
    replies: Vec<(u8, MavMessage)>,
    events: Vec<(f64, u8, MissionEvent)>,
}

/// Something the missions want logged.
#[derive(Debug, Clone, PartialEq)]
pub enum MissionEvent {
    /// The external leader's mission.
    Leader(LeaderEvent),
    /// A follower's fence.
    Fence(FenceEvent),
}

impl Missions {
    /// The missions of `scenario` for a station of id `station_id`, arming tried for up to
    /// `arm_timeout` [s].
    pub fn new(scenario: &crate::Scenario, station_id: u8, arm_timeout: f64) -> Self {
        let leader = scenario.leader_mission.as_ref().map(|m| {
            let id = scenario.leader.system_id;
            let items = mission_items(&m.mission, m.speed, &scenario.home);
            (id, LeaderAuto::new(id, items, arm_timeout))
        });
        let fences = scenario
            .fence
            .as_ref()
            .map(|f| {
                let vertices = f.vertices_geodetic(&scenario.home);
                scenario
                    .followers
                    .iter()
                    .filter(|v| v.autopilot == proto::autopilot::Autopilot::ArdupilotRover)
                    .map(|v| {
                        let id = v.robot.system_id;
                        let setup = FenceSetup::new(id, &vertices, f.margin(), scenario.delay);
                        (id, (setup, false))
                    })
                    .collect()
            })
            .unwrap_or_default();
        Self {
            station_id,
            leader,
            fences,
            replies: Vec::new(),
            events: Vec::new(),
        }
    }

    /// The external leader's mission, if it has one.
    pub fn leader(&self) -> Option<&LeaderAuto> {
        self.leader.as_ref().map(|(_, l)| l)
    }

    /// Nothing is being set up any more: the leader drives its mission or gave up (or has
    /// none).
    pub fn settled(&self) -> bool {
        // A vehicle not heard yet is waited for as every vehicle is (the wait for vehicles),
        // not for the arming timeout.
        self.leader().is_none_or(|l| {
            !l.heard || matches!(l.phase, LeaderPhase::Driving | LeaderPhase::Failed)
        }) && self
            .fences
            .values()
            .all(|(f, released)| *released || (f.phase == FencePhase::Waiting && !f.heard))
    }

    /// A follower's fence, if it has one.
    pub fn fence(&self, sysid: u8) -> Option<&FenceSetup> {
        self.fences.get(&sysid).map(|(f, _)| f)
    }

    /// Whether `sysid`'s heartbeats are kept from the commander: its fence is not settled
    /// yet, so it is not to be armed. The first heartbeat let through marks it released.
    pub fn holds_back(&mut self, sysid: u8) -> bool {
        match self.fences.get_mut(&sysid) {
            Some((f, released)) if f.settled() => {
                *released = true;
                false
            }
            Some(_) => true,
            None => false,
        }
    }

    /// A stock vehicle's heartbeat.
    pub fn on_heartbeat(&mut self, now: f64, sysid: u8, status: proto::contract::StockStatus) {
        if let Some((id, l)) = &mut self.leader {
            if *id == sysid {
                if status.autopilot == proto::autopilot::Autopilot::ArdupilotRover {
                    l.on_heartbeat(now, status.custom_mode, status.armed, status.initialising());
                } else if l.phase == LeaderPhase::Waiting {
                    l.heard = true;
                    l.fail(
                        now,
                        format!(
                            "its heartbeat says {}: a mission is uploaded and driven in AUTO on \
                             ArduPilot Rover only",
                            status.autopilot
                        ),
                    );
                }
            }
        }
        if let Some((f, _)) = self.fences.get_mut(&sysid) {
            f.on_heartbeat(now, status.initialising());
        }
        self.collect();
    }

    /// A COMMAND_ACK addressed to the station.
    pub fn on_ack(&mut self, now: f64, sysid: u8, command: MavCmd, result: MavResult) {
        if let Some((id, l)) = &mut self.leader {
            if *id == sysid {
                l.on_ack(now, command, result);
            }
        }
        self.collect();
    }

    /// A mission-protocol message from `sysid`: taken if it is addressed to the station
    /// (or to everyone), its answers queued for the next poll.
    #[allow(deprecated)]
    pub fn on_message(&mut self, now: f64, sysid: u8, msg: &MavMessage) {
        let target = match msg {
            MavMessage::MISSION_REQUEST_INT(r) => r.target_system,
            MavMessage::MISSION_REQUEST(r) => r.target_system,
            MavMessage::MISSION_ACK(a) => a.target_system,
            MavMessage::PARAM_VALUE(_) => self.station_id,
            _ => return,
        };
        if target != self.station_id && target != 0 {
            return;
        }
        if let Some((id, l)) = &mut self.leader {
            if *id == sysid {
                let out = l.on_message(now, msg);
                self.replies.extend(out.into_iter().map(|m| (sysid, m)));
            }
        }
        if let Some((f, _)) = self.fences.get_mut(&sysid) {
            let out = f.on_message(now, msg);
            self.replies.extend(out.into_iter().map(|m| (sysid, m)));
        }
        self.collect();
    }

    fn collect(&mut self) {
        if let Some((id, l)) = &mut self.leader {
            for (at, e) in l.take_events() {
                self.events.push((at, *id, MissionEvent::Leader(e)));
            }
        }
        for (id, (f, _)) in &mut self.fences {
            for (at, e) in f.take_events() {
                self.events.push((at, *id, MissionEvent::Fence(e)));
            }
        }
    }

    /// What is due at `now`: the queued answers, re-sends and the leader's commands.
    pub fn poll(&mut self, now: f64) -> Vec<(u8, MavMessage)> {
        let mut out = std::mem::take(&mut self.replies);
        if let Some((id, l)) = &mut self.leader {
            out.extend(l.poll(now).into_iter().map(|m| (*id, m)));
        }
        for (id, (f, _)) in &mut self.fences {
            out.extend(f.poll(now).into_iter().map(|m| (*id, m)));
        }
        self.collect();
        out
    }

    /// Station time by which [`Missions::poll`] must be called again (at once when answers
    /// wait).
    pub fn next_deadline(&self) -> f64 {
        if !self.replies.is_empty() {
            return f64::NEG_INFINITY;
        }
        self.fences.values().map(|(f, _)| f.next_deadline()).fold(
            self.leader()
                .map_or(f64::INFINITY, LeaderAuto::next_deadline),
            f64::min,
        )
    }

    /// Events since the last call, by system id.
    pub fn take_events(&mut self) -> Vec<(f64, u8, MissionEvent)> {
        std::mem::take(&mut self.events)
    }
}

#[cfg(test)]
#[allow(deprecated)]
mod tests {
    use super::*;
    use proto::dialect::{MISSION_ACK_DATA, MISSION_REQUEST_DATA, MISSION_REQUEST_INT_DATA};

    fn items(n: usize) -> Vec<Item> {
        (0..n)
            .map(|i| Item {
                command: MavCmd::MAV_CMD_NAV_WAYPOINT,
                frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
                params: [0.0; 4],
                lat: -35.0 + i as f64 * 1e-5,
                lon: 149.0,
                alt: 0.0,
            })
            .collect()
    }

    fn request(seq: u16, t: MavMissionType) -> MavMessage {
        MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq,
            target_system: 255,
            target_component: 190,
            mission_type: t,
        })
    }

    fn ack(r: MavMissionResult, t: MavMissionType) -> MavMessage {
        MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: 255,
            target_component: 190,
            mavtype: r,
            mission_type: t,
            opaque_id: 0,
        })
    }

    const FENCE: MavMissionType = MavMissionType::MAV_MISSION_TYPE_FENCE;
    const MISSION: MavMissionType = MavMissionType::MAV_MISSION_TYPE_MISSION;

    fn seq_of(m: &[MavMessage]) -> Vec<u16> {
        m.iter()
            .map(|m| match m {
                MavMessage::MISSION_ITEM_INT(i) => i.seq,
                other => panic!("{other:?}"),
            })
            .collect()
    }

    #[test]
    fn an_upload_counts_answers_each_request_and_ends_on_the_ack() {
        let mut u = Upload::new(7, FENCE, items(3), 0.0);
        u.start(0.0);
        let out = u.poll(0.0);
        let MavMessage::MISSION_COUNT(c) = &out[0] else {
            panic!("{out:?}")
        };
        assert_eq!((c.count, c.target_system, c.mission_type), (3, 7, FENCE));
        // A request of another type is not this upload's.
        assert!(u.on_message(0.1, &request(0, MISSION)).is_empty());
        assert_eq!(seq_of(&u.on_message(0.1, &request(0, FENCE))), [0]);
        // The deprecated MISSION_REQUEST is answered alike, and one asked again is sent again.
        let old = MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
            seq: 1,
            target_system: 255,
            target_component: 190,
            mission_type: FENCE,
        });
        assert_eq!(seq_of(&u.on_message(0.2, &old)), [1]);
        assert_eq!(seq_of(&u.on_message(0.3, &request(1, FENCE))), [1]);
        assert!(
            u.on_message(0.3, &request(9, FENCE)).is_empty(),
            "out of range"
        );
        let out = u.on_message(0.4, &request(2, FENCE));
        let MavMessage::MISSION_ITEM_INT(i) = &out[0] else {
            panic!()
        };
        assert_eq!(
            (i.x, i.y, i.mission_type),
            (-349_999_800, 1_490_000_000, FENCE)
        );
        // An ACCEPTED of another type does not end it; its own does.
        u.on_message(0.5, &ack(MavMissionResult::MAV_MISSION_ACCEPTED, MISSION));
        assert!(!u.ended());
        u.on_message(0.5, &ack(MavMissionResult::MAV_MISSION_ACCEPTED, FENCE));
        assert_eq!(u.state, UploadState::Accepted);
        assert_eq!(u.sent_items, 4);
        let ev = u.take_events();
        assert_eq!(ev.last().unwrap().1, UploadEvent::Accepted(FENCE, 3, 4));
        assert!(u.poll(10.0).is_empty());
    }

    #[test]
    fn silence_is_retried_then_given_up_and_errors_are_named() {
        let mut u = Upload::new(7, MISSION, items(2), 0.25);
        assert_eq!(retry(0.25), 2.0);
        u.start(0.0);
        let mut counts = 0;
        let mut t = 0.0;
        while !u.ended() && t < 100.0 {
            counts += u.poll(t).len();
            t += 0.5;
        }
        assert_eq!(
            (counts, u.state.clone()),
            (MAX_TRIES as usize, UploadState::TimedOut)
        );
        assert!((u.ended_at.unwrap() - 2.0 * MAX_TRIES as f64).abs() < 0.5 + 1e-9);
        assert_eq!(
            u.take_events().last().unwrap().1,
            UploadEvent::TimedOut(MISSION, None)
        );
        // The last item is sent again when no ACK comes.
        let mut u = Upload::new(7, MISSION, items(2), 0.0);
        u.start(0.0);
        u.poll(0.0);
        u.on_message(0.1, &request(0, MISSION));
        u.on_message(0.2, &request(1, MISSION));
        assert!(u.poll(1.0).is_empty());
        assert_eq!(seq_of(&u.poll(1.8)), [1]);
        u.on_message(2.0, &ack(MavMissionResult::MAV_MISSION_NO_SPACE, MISSION));
        assert_eq!(u.state, UploadState::Refused("NO_SPACE"));
        assert_eq!(
            u.take_events().last().unwrap().1,
            UploadEvent::Refused(MISSION, "NO_SPACE")
        );
        // An ACCEPTED before the last item was asked for is not this upload's.
        let mut u = Upload::new(7, MISSION, items(2), 0.0);
        u.start(0.0);
        u.poll(0.0);
        u.on_message(0.1, &ack(MavMissionResult::MAV_MISSION_ACCEPTED, MISSION));
        assert_eq!(u.state, UploadState::Counting);
        u.on_message(0.1, &ack(MavMissionResult::MAV_MISSION_DENIED, MISSION));
        assert_eq!(u.state, UploadState::Refused("DENIED"));
    }

    #[test]
    fn fence_items_carry_the_vertex_count() {
        let f = fence_items(&[(-35.0, 149.0), (-35.0, 149.001), (-35.001, 149.0)]);
        assert!(f.iter().all(|i| i.params[0] == 3.0
            && i.command == MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION));
    }

    #[test]
    fn the_leader_is_uploaded_put_in_auto_and_armed_through_not_now() {
        use proto::autopilot::ardupilot_rover::{AUTO, HOLD};
        let mut l = LeaderAuto::new(1, items(2), 60.0);
        l.on_heartbeat(0.0, 16, false, true);
        assert_eq!(l.phase, LeaderPhase::Waiting);
        l.on_heartbeat(1.0, HOLD, false, false);
        assert_eq!(l.phase, LeaderPhase::Uploading);
        assert!(matches!(l.poll(1.0)[0], MavMessage::MISSION_COUNT(_)));
        l.on_message(1.1, &request(0, MISSION));
        l.on_message(1.2, &request(1, MISSION));
        l.on_message(1.3, &ack(MavMissionResult::MAV_MISSION_ACCEPTED, MISSION));
        assert_eq!(l.phase, LeaderPhase::Auto);
        let MavMessage::COMMAND_LONG(c) = &l.poll(1.3)[0] else {
            panic!()
        };
        assert_eq!((c.command, c.param2), (MavCmd::MAV_CMD_DO_SET_MODE, 10.0));
        l.on_ack(
            1.4,
            MavCmd::MAV_CMD_DO_SET_MODE,
            MavResult::MAV_RESULT_ACCEPTED,
        );
        l.on_heartbeat(1.5, AUTO, false, false);
        assert_eq!(l.phase, LeaderPhase::Arming);
        // The firmware goes back to MANUAL once booted: AUTO again.
        l.on_heartbeat(1.6, proto::autopilot::ardupilot_rover::MANUAL, false, false);
        assert_eq!(l.phase, LeaderPhase::Auto);
        assert!(matches!(&l.poll(1.6)[0], MavMessage::COMMAND_LONG(c) if c.param2 == 10.0));
        l.on_heartbeat(1.7, AUTO, false, false);
        assert_eq!(l.phase, LeaderPhase::Arming);
        let mut arms = 0;
        let mut t = 1.5;
        // "Not now" for 20 s, then it arms.
        while l.phase == LeaderPhase::Arming && t < 40.0 {
            for m in l.poll(t) {
                let MavMessage::COMMAND_LONG(c) = m else {
                    panic!()
                };
                assert_eq!(c.command, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM);
                arms += 1;
                let r = if t < 21.5 {
                    MavResult::MAV_RESULT_FAILED
                } else {
                    MavResult::MAV_RESULT_ACCEPTED
                };
                l.on_ack(t, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, r);
                l.on_heartbeat(t, AUTO, r == MavResult::MAV_RESULT_ACCEPTED, false);
            }
            t += 0.1;
        }
        assert_eq!(l.phase, LeaderPhase::Driving);
        assert!((18..=22).contains(&arms), "{arms} tries at 1 s");
        // A firmware that never arms is given up at the timeout.
        let mut l = LeaderAuto::new(1, items(1), 5.0);
        l.on_heartbeat(0.0, HOLD, false, false);
        l.poll(0.0);
        l.on_message(0.1, &request(0, MISSION));
        l.on_message(0.2, &ack(MavMissionResult::MAV_MISSION_ACCEPTED, MISSION));
        l.on_heartbeat(0.3, AUTO, false, false);
        let mut t = 0.3;
        while l.phase == LeaderPhase::Arming && t < 20.0 {
            if !l.poll(t).is_empty() {
                l.on_ack(
                    t,
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                    MavResult::MAV_RESULT_FAILED,
                );
            }
            t += 0.1;
        }
        assert_eq!(l.phase, LeaderPhase::Failed);
        assert!(t < 7.0, "{t}");
        // A mission the firmware refuses ends it.
        let mut l = LeaderAuto::new(1, items(1), 5.0);
        l.on_heartbeat(0.0, HOLD, false, false);
        l.poll(0.0);
        l.on_message(
            0.1,
            &ack(MavMissionResult::MAV_MISSION_INVALID_SEQUENCE, MISSION),
        );
        assert_eq!(l.phase, LeaderPhase::Failed);
        let ev = l.take_events();
        assert!(
            matches!(&ev.last().unwrap().1, LeaderEvent::Failed(w) if w.contains("INVALID_SEQUENCE")),
            "{ev:?}"
        );
    }

    #[test]
    fn a_fence_is_uploaded_then_enabled_param_by_param_each_confirmed() {
        let vertices = [(-35.0, 149.0), (-35.0, 149.001), (-35.001, 149.0)];
        let mut f = FenceSetup::new(2, &vertices, 1.5, 0.0);
        f.on_heartbeat(0.0, true);
        assert_eq!(f.phase, FencePhase::Waiting);
        f.on_heartbeat(1.0, false);
        assert!(
            matches!(&f.poll(1.0)[0], MavMessage::MISSION_COUNT(c) if c.count == 3
            && c.mission_type == FENCE)
        );
        for seq in 0..3 {
            let out = f.on_message(1.1, &request(seq, FENCE));
            assert!(matches!(&out[0], MavMessage::MISSION_ITEM_INT(i) if i.param1 == 3.0));
        }
        f.on_message(1.2, &ack(MavMissionResult::MAV_MISSION_ACCEPTED, FENCE));
        assert_eq!(f.phase, FencePhase::Enabling);
        let echo = |name: &str, v: f32| {
            let mut id = [0u8; 16];
            id[..name.len()].copy_from_slice(name.as_bytes());
            MavMessage::PARAM_VALUE(proto::dialect::PARAM_VALUE_DATA {
                param_value: v,
                param_count: 1,
                param_index: 0,
                param_id: id.into(),
                param_type: proto::dialect::MavParamType::MAV_PARAM_TYPE_REAL32,
            })
        };
        let mut t = 1.2;
        let mut set = Vec::new();
        while f.phase == FencePhase::Enabling && t < 30.0 {
            for m in f.poll(t) {
                let MavMessage::PARAM_SET(p) = m else {
                    panic!()
                };
                let name: String = p
                    .param_id
                    .iter()
                    .map(|&b| b as char)
                    .filter(|c| *c != '\0')
                    .collect();
                // The first answer of each is its old value; the set is sent again.
                if !set.contains(&name) {
                    set.push(name.clone());
                    f.on_message(t, &echo(&name, 0.0));
                } else {
                    f.on_message(t, &echo(&name, p.param_value));
                }
            }
            t += 0.1;
        }
        assert_eq!(f.phase, FencePhase::Enabled);
        assert_eq!(
            set,
            ["FENCE_TYPE", "FENCE_ACTION", "FENCE_MARGIN", "FENCE_ENABLE"]
        );
        let ev: Vec<FenceEvent> = f.take_events().into_iter().map(|e| e.1).collect();
        assert!(ev.contains(&FenceEvent::Set("FENCE_MARGIN", 1.5)), "{ev:?}");
        assert_eq!(ev.last(), Some(&FenceEvent::Enabled));
        // A vehicle that never confirms is given up and armed without it.
        let mut f = FenceSetup::new(2, &vertices, 1.0, 0.0);
        f.on_heartbeat(0.0, false);
        let mut t = 0.0;
        while !f.settled() && t < 60.0 {
            f.poll(t);
            t += 0.1;
        }
        assert_eq!(f.phase, FencePhase::Failed);
    }
}
