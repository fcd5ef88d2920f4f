//! Where the ground station's frames go: the one owner of routing. A run has one or more
//! links (transports, or the network world's simulated lines), each serving any number of
//! vehicles. A vehicle is reached over the link it was configured on, or else over the link
//! (and, on a shared socket, the peer address) its last accepted frame came from. Routes are
//! learnt only from frames the ground-station core accepted, so a forged frame cannot
//! redirect a vehicle's setpoints. The transports themselves do not route: they send where
//! they are told.
//!
//! Tools on the `--forward` endpoints (MAVProxy, QGroundControl) talk back: [`tool_relay`]
//! decides which of their frames go on to a vehicle (commands and parameter requests, byte
//! for byte) and [`ToolRelayStats`] counts what was relayed and what was not.

use proto::frame::RawFrame;
use serde::Serialize;
use std::collections::BTreeMap;
use std::net::SocketAddr;

/// The messages a tool may send on to a vehicle, by MAVLink message id: what MAVProxy's
/// `mode`, `arm`, `param fetch` and `param set` and QGroundControl's equivalents send.
pub const TOOL_MESSAGES: [(u32, &str); 6] = [
    (11, "SET_MODE"),
    (20, "PARAM_REQUEST_READ"),
    (21, "PARAM_REQUEST_LIST"),
    (23, "PARAM_SET"),
    (75, "COMMAND_INT"),
    (76, "COMMAND_LONG"),
];

/// Why a tool's frame was not relayed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NotRelayed {
    /// A message tools may not send on (setpoints, heartbeats, REQUEST_DATA_STREAM, ...).
    Message,
    /// Addressed to a system that is not a vehicle of the fleet.
    NotForFleet,
    /// Its payload does not decode.
    Undecodable,
}

/// Whether a frame from a tool goes on to the fleet: `Ok(target)` for a command or parameter
/// message addressed to a vehicle of `fleet` (or to every vehicle, 0).
pub fn tool_relay(frame: &RawFrame, fleet: &[u8]) -> Result<u8, NotRelayed> {
    if !TOOL_MESSAGES.iter().any(|(id, _)| *id == frame.msgid()) {
        return Err(NotRelayed::Message);
    }
    frame.decode().map_err(|_| NotRelayed::Undecodable)?;
    let target = frame.target_system();
    if target == 0 || fleet.contains(&target) {
        Ok(target)
    } else {
        Err(NotRelayed::NotForFleet)
    }
}

/// What the tools sent and what became of it.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct ToolRelayStats {
    /// Frames relayed to a vehicle (a broadcast counts once).
    pub relayed: u64,
    /// Relayed frames by message name.
    pub relayed_by_message: BTreeMap<&'static str, u64>,
    /// Relayed frames by target system id (0: every vehicle).
    pub relayed_by_target: BTreeMap<u8, u64>,
    /// Not relayed: messages tools may not send on, by message id.
    pub not_relayed_by_msgid: BTreeMap<u32, u64>,
    /// Not relayed: a command or parameter message for a system outside the fleet.
    pub not_for_fleet: u64,
    /// Not relayed: did not decode.
    pub undecodable: u64,
}

impl ToolRelayStats {
    /// Counts the fate of `frame`.
    pub fn count(&mut self, frame: &RawFrame, fate: Result<u8, NotRelayed>) {
        match fate {
            Ok(target) => {
                self.relayed += 1;
                let name = TOOL_MESSAGES
                    .iter()
                    .find(|(id, _)| *id == frame.msgid())
                    .map_or("?", |(_, n)| n);
                *self.relayed_by_message.entry(name).or_default() += 1;
                *self.relayed_by_target.entry(target).or_default() += 1;
            }
            Err(NotRelayed::Message) => {
                *self.not_relayed_by_msgid.entry(frame.msgid()).or_default() += 1
            }
            Err(NotRelayed::NotForFleet) => self.not_for_fleet += 1,
            Err(NotRelayed::Undecodable) => self.undecodable += 1,
        }
    }

    /// Frames not relayed, for every reason.
    pub fn not_relayed(&self) -> u64 {
        self.not_relayed_by_msgid.values().sum::<u64>() + self.not_for_fleet + self.undecodable
    }
}

/// Where on a link a frame goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Dest {
    /// The link's one fixed peer (`udpout`, `tcpout`, serial, a simulated line).
    Remote,
    /// This peer of a shared socket (`udpin`, `tcpin`).
    Peer(SocketAddr),
}

/// One frame's destination: a link and where on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct Route {
    /// Index of the link.
    pub link: usize,
    /// Where on the link.
    pub dest: Dest,
}

impl Route {
    /// Where a frame received on `link` from `from` came from.
    pub fn at(link: usize, from: Option<SocketAddr>) -> Self {
        Route {
            link,
            dest: from.map_or(Dest::Remote, Dest::Peer),
        }
    }
}

impl std::fmt::Display for Route {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.dest {
            Dest::Remote => write!(f, "link {}", self.link),
            Dest::Peer(a) => write!(f, "link {} peer {a}", self.link),
        }
    }
}

/// Conflicting sources named so far, at most: each (system, address) is named once.
const NAMED_CONFLICTS: usize = 1024;

/// Routing by system id over a fixed set of links.
#[derive(Debug, Clone)]
pub struct Router {
    links: usize,
    configured: BTreeMap<u8, usize>,
    /// Learnt from accepted frames: the link, and the peer address when the link told one,
    /// and when it last spoke [s, station clock].
    learnt: BTreeMap<u8, (Route, f64)>,
    /// Second sources already named in an event.
    named: std::collections::BTreeSet<(u8, Route)>,
}

impl Router {
    /// A router over `links.len()` links, link `i` configured to serve the system ids
    /// `links[i]` (more are learnt from traffic).
    pub fn new(links: &[Vec<u8>]) -> Self {
        let configured = links
            .iter()
            .enumerate()
            .flat_map(|(i, ids)| ids.iter().map(move |id| (*id, i)))
            .collect();
        Self {
            links: links.len(),
            configured,
            learnt: BTreeMap::new(),
            named: Default::default(),
        }
    }

    /// Whether a frame claiming `sysid` may be taken from `link`: a vehicle configured on one
    /// link is refused on any other (`wrong_sender`), since anyone can claim any id.
    pub fn admits(&self, sysid: u8, link: usize) -> bool {
        self.configured.get(&sysid).is_none_or(|&c| c == link)
    }

    /// Whether a frame of `sysid` on `link` from `from` at `now` is a second source: its
    /// route is live (heard within [`proto::route::ROUTE_SILENCE`]) elsewhere, and the frame
    /// is not vouched for (signed and checked). Then the live route is returned, with whether
    /// this source is named for the first time, and the frame must not be believed.
    pub fn conflict(
        &mut self,
        sysid: u8,
        link: usize,
        from: Option<SocketAddr>,
        now: f64,
        vouched: bool,
    ) -> Option<(Route, Route, bool)> {
        let new = Route::at(link, from);
        let live =
            proto::route::decide(self.learnt.get(&sysid).copied(), new, now, vouched).err()?;
        let first = self.named.len() < NAMED_CONFLICTS && self.named.insert((sysid, new));
        Some((live, new, first))
    }

    /// Learns from a frame of `sysid` that the core accepted, received on `link` from `from`
    /// (the peer address on a shared socket, `None` on a point-to-point link) at `now`, after
    /// [`Router::conflict`] let it through. Returns the route it had when it moved.
    pub fn learn(
        &mut self,
        sysid: u8,
        link: usize,
        from: Option<SocketAddr>,
        now: f64,
    ) -> Option<Route> {
        let new = Route::at(link, from);
        let old = self.learnt.insert(sysid, (new, now)).map(|(r, _)| r);
        old.filter(|r| *r != new)
    }

    /// Where a frame for `target_system` goes. Broadcast (0) goes once to every distinct
    /// known peer of every link, or to a link's fixed peer while it has taught no peer. A
    /// known vehicle gets it where it was last heard; a vehicle not heard from yet gets it
    /// over its configured link's fixed peer, or, unconfigured, over every link's.
    pub fn routes(&self, target_system: u8) -> Vec<Route> {
        if target_system != 0 {
            if let Some((r, _)) = self.learnt.get(&target_system) {
                return vec![*r];
            }
            let links: Vec<usize> = match self.configured.get(&target_system) {
                Some(&l) => vec![l],
                None => (0..self.links).collect(),
            };
            return links
                .into_iter()
                .map(|link| Route {
                    link,
                    dest: Dest::Remote,
                })
                .collect();
        }
        let mut out = Vec::new();
        for link in 0..self.links {
            let mut dests: Vec<Dest> = self
                .learnt
                .values()
                .filter(|(r, _)| r.link == link)
                .map(|(r, _)| r.dest)
                .collect();
            dests.sort();
            dests.dedup();
            if dests.is_empty() {
                dests.push(Dest::Remote);
            }
            out.extend(dests.into_iter().map(|dest| Route { link, dest }));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::contract::{Heartbeat, TargetSetpoint};
    use proto::dialect::{
        MavCmd, MavParamType, COMMAND_LONG_DATA, PARAM_REQUEST_LIST_DATA, PARAM_SET_DATA,
    };
    use proto::frame::encode_v2;
    use proto::MavMessage;

    #[test]
    fn tools_may_send_commands_and_parameter_requests_to_the_fleet_only() {
        let frame = |m: &MavMessage| RawFrame::parse(&encode_v2(m, 255, 230, 0)).unwrap();
        let command = |target| {
            frame(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                param1: 1.0,
                target_system: target,
                target_component: 1,
                ..COMMAND_LONG_DATA::default()
            }))
        };
        let fleet = [1, 2, 3];
        let mut stats = ToolRelayStats::default();
        let cases = [
            (command(2), Ok(2)),
            (command(0), Ok(0)),
            (command(9), Err(NotRelayed::NotForFleet)),
            (
                frame(&MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
                    target_system: 3,
                    target_component: 1,
                })),
                Ok(3),
            ),
            (
                frame(&MavMessage::PARAM_SET(PARAM_SET_DATA {
                    param_value: 1.0,
                    target_system: 1,
                    target_component: 1,
                    param_id: "STA_K1_1".into(),
                    param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
                })),
                Ok(1),
            ),
            // A setpoint from a tool never reaches a vehicle, nor does its heartbeat.
            (
                frame(
                    &TargetSetpoint {
                        time_of_validity_ms: 0,
                        target_system: 2,
                        position: [5.0, 5.0],
                        velocity: [0.0, 0.0],
                    }
                    .encode(),
                ),
                Err(NotRelayed::Message),
            ),
            (frame(&Heartbeat::Gcs.encode()), Err(NotRelayed::Message)),
        ];
        for (f, want) in cases {
            let fate = tool_relay(&f, &fleet);
            assert_eq!(fate, want, "{:?}", f.decode());
            stats.count(&f, fate);
        }
        assert_eq!((stats.relayed, stats.not_relayed()), (4, 3));
        assert_eq!(stats.relayed_by_message["COMMAND_LONG"], 2);
        assert_eq!(stats.not_relayed_by_msgid[&84], 1);
        assert_eq!(stats.relayed_by_target[&0], 1);
    }

    fn addr(port: u16) -> SocketAddr {
        ([127, 0, 0, 1], port).into()
    }

    #[test]
    fn configured_links_admit_only_their_vehicles() {
        let r = Router::new(&[vec![1], vec![2, 3]]);
        assert!(r.admits(1, 0) && !r.admits(1, 1));
        assert!(r.admits(3, 1) && !r.admits(3, 0));
        assert!(
            r.admits(9, 0) && r.admits(9, 1),
            "unconfigured ids may come from anywhere"
        );
    }

    #[test]
    fn vehicles_are_reached_where_they_were_last_heard() {
        let mut r = Router::new(&[vec![1, 2, 3]]);
        assert_eq!(
            r.routes(2),
            vec![Route {
                link: 0,
                dest: Dest::Remote
            }]
        );
        r.learn(2, 0, Some(addr(5000)), 0.0);
        r.learn(3, 0, Some(addr(5000)), 0.0);
        r.learn(1, 0, Some(addr(6000)), 0.0);
        assert_eq!(r.routes(2)[0].dest, Dest::Peer(addr(5000)));
        // Someone else speaking for 2 while it is live: a conflict, named once, no new route.
        let (live, other, first) = r.conflict(2, 0, Some(addr(7000)), 1.0, false).unwrap();
        assert_eq!(
            (live, other, first),
            (
                Route::at(0, Some(addr(5000))),
                Route::at(0, Some(addr(7000))),
                true
            )
        );
        assert!(!r.conflict(2, 0, Some(addr(7000)), 1.1, false).unwrap().2);
        assert!(
            r.conflict(2, 0, Some(addr(7000)), 1.1, true).is_none(),
            "a signed frame may move it"
        );
        assert_eq!(r.routes(2)[0].dest, Dest::Peer(addr(5000)));
        // A vehicle that restarts from a new port is followed there once the old is silent.
        let at = proto::route::ROUTE_SILENCE;
        assert!(r.conflict(2, 0, Some(addr(5001)), at, false).is_none());
        assert_eq!(
            r.learn(2, 0, Some(addr(5001)), at),
            Some(Route::at(0, Some(addr(5000))))
        );
        assert_eq!(r.learn(2, 0, Some(addr(5001)), at + 0.1), None);
        assert_eq!(r.routes(2)[0].dest, Dest::Peer(addr(5001)));
        let broadcast: Vec<Dest> = r.routes(0).into_iter().map(|r| r.dest).collect();
        assert_eq!(
            broadcast,
            vec![
                Dest::Peer(addr(5000)),
                Dest::Peer(addr(5001)),
                Dest::Peer(addr(6000))
            ],
            "one copy per distinct peer"
        );
    }

    #[test]
    fn broadcast_reaches_every_link_even_before_any_peer_is_known() {
        let mut r = Router::new(&[vec![1], vec![2]]);
        assert_eq!(r.routes(0).len(), 2);
        r.learn(2, 1, None, 0.0);
        assert_eq!(
            r.routes(0),
            vec![
                Route {
                    link: 0,
                    dest: Dest::Remote
                },
                Route {
                    link: 1,
                    dest: Dest::Remote
                }
            ]
        );
        assert_eq!(
            r.routes(7).len(),
            2,
            "an unknown vehicle is tried everywhere"
        );
    }
}
