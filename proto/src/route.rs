//! Routing by system id for one socket that serves many vehicles.
//!
//! rust-mavlink's `udpin` answers only the last peer it heard from; a ground
//! station or link emulator serving a fleet needs each vehicle's own address.
//! Transports do not route: their users keep this table, learn it from the
//! source addresses `Transport::recv` reports (from every frame, or only from
//! frames they accepted), and hand `route(target)` to
//! `TransportSender::send_to` as `Dest::Peers`. A route is not taken by whoever claims a
//! system id: it moves to a new address only once the old one has fallen silent
//! ([`ROUTE_SILENCE`]); a second live address is a conflict ([`Learnt::Conflict`]).

use std::collections::BTreeMap;
use std::net::SocketAddr;

/// How long a system's address must have been silent before another address may take its
/// route [s]. Every vehicle sends a heartbeat each second (and telemetry far more often), so
/// two missed heartbeats: a vehicle that restarts from a new port is followed after this,
/// while a stranger sending in its name alongside it is a conflict, never a new route.
pub const ROUTE_SILENCE: f64 = 2.0;

/// What one frame from `addr` did to the route of its system.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Learnt {
    /// The system's first address.
    New,
    /// The address it already had.
    Same,
    /// A new address, taken because the old one had fallen silent (or the caller vouched
    /// for the frame: it was signed).
    Moved {
        /// The address the route had.
        from: SocketAddr,
    },
    /// A second address speaking for a system whose address is still live: the route
    /// stays where it was and the frame should not be believed.
    Conflict {
        /// The address the route keeps.
        live: SocketAddr,
    },
}

/// The rule every route table follows: where `sysid`'s route goes after a frame from `new`
/// at `now`, given the address it had and when that address last spoke.
pub fn decide<A: Copy + PartialEq>(
    had: Option<(A, f64)>,
    new: A,
    now: f64,
    vouched: bool,
) -> Result<Option<A>, A> {
    match had {
        None => Ok(None),
        Some((a, _)) if a == new => Ok(Some(a)),
        Some((a, heard)) if vouched || now - heard >= ROUTE_SILENCE => Ok(Some(a)),
        Some((a, _)) => Err(a),
    }
}

#[derive(Debug, Clone, Copy)]
struct Peer {
    addr: SocketAddr,
    heard: f64,
}

/// `sysid -> SocketAddr`, learnt by its owner from received frames.
#[derive(Debug, Clone, Default)]
pub struct PeerTable {
    peers: BTreeMap<u8, Peer>,
    moves: u64,
    conflicts: u64,
}

impl PeerTable {
    /// An empty table.
    pub fn new() -> Self {
        Self::default()
    }

    /// Record that `sysid` spoke from `addr` at `now` [s, the caller's clock]. A vehicle
    /// that restarts from a new port takes its entry over once the old port has been silent
    /// for [`ROUTE_SILENCE`]; until then a second address is a [`Learnt::Conflict`], counted,
    /// and the entry stays.
    pub fn learn(&mut self, sysid: u8, addr: SocketAddr, now: f64) -> Learnt {
        let had = self.peers.get(&sysid).map(|p| (p.addr, p.heard));
        match decide(had, addr, now, false) {
            Err(live) => {
                self.conflicts += 1;
                Learnt::Conflict { live }
            }
            Ok(old) => {
                self.peers.insert(sysid, Peer { addr, heard: now });
                match old {
                    None => Learnt::New,
                    Some(a) if a == addr => Learnt::Same,
                    Some(from) => {
                        self.moves += 1;
                        Learnt::Moved { from }
                    }
                }
            }
        }
    }

    /// Routes that moved to a new address so far.
    pub fn moves(&self) -> u64 {
        self.moves
    }

    /// Frames from a second address while a system's route was live, so far.
    pub fn conflicts(&self) -> u64 {
        self.conflicts
    }

    /// Where a frame for `target_system` goes: that system's address, or for
    /// target 0 (broadcast) every distinct known address. Unknown targets get
    /// nothing: sending a vehicle's commands to its neighbours would be worse
    /// than dropping them.
    pub fn route(&self, target_system: u8) -> Vec<SocketAddr> {
        if target_system == 0 {
            let mut all: Vec<SocketAddr> = self.peers.values().map(|p| p.addr).collect();
            all.sort();
            all.dedup();
            all
        } else {
            self.get(target_system).into_iter().collect()
        }
    }

    /// The address `sysid` was last heard from.
    pub fn get(&self, sysid: u8) -> Option<SocketAddr> {
        self.peers.get(&sysid).map(|p| p.addr)
    }

    /// Known `(sysid, addr)` pairs in system id order.
    pub fn iter(&self) -> impl Iterator<Item = (u8, SocketAddr)> + '_ {
        self.peers.iter().map(|(s, p)| (*s, p.addr))
    }

    /// Number of known systems.
    pub fn len(&self) -> usize {
        self.peers.len()
    }

    /// True when no system is known.
    pub fn is_empty(&self) -> bool {
        self.peers.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn addr(port: u16) -> SocketAddr {
        SocketAddr::from(([127, 0, 0, 1], port))
    }

    #[test]
    fn routes_by_sysid_and_broadcasts() {
        let mut t = PeerTable::new();
        assert!(t.route(0).is_empty());
        assert_eq!(t.learn(1, addr(1001), 0.0), Learnt::New);
        assert_eq!(t.learn(2, addr(1002), 0.0), Learnt::New);
        assert_eq!(t.learn(2, addr(1002), 0.1), Learnt::Same);
        // Two components of one vehicle share an address: broadcast sends once.
        t.learn(3, addr(1002), 0.1);
        assert_eq!(t.route(1), vec![addr(1001)]);
        assert_eq!(t.route(2), vec![addr(1002)]);
        assert_eq!(t.route(0), vec![addr(1001), addr(1002)]);
        assert!(t.route(9).is_empty());
    }

    #[test]
    fn restart_from_new_port_replaces_entry_once_the_old_is_silent() {
        let mut t = PeerTable::new();
        t.learn(1, addr(1001), 0.0);
        t.learn(1, addr(1001), 1.0);
        // A second address while the first still speaks: a conflict, the route stays.
        let c = t.learn(1, addr(2001), 1.5);
        assert_eq!(c, Learnt::Conflict { live: addr(1001) });
        assert_eq!(t.route(1), vec![addr(1001)]);
        assert_eq!(t.learn(1, addr(1001), 1.9), Learnt::Same);
        assert_eq!(
            t.learn(1, addr(2001), 1.9 + ROUTE_SILENCE - 0.01),
            Learnt::Conflict { live: addr(1001) }
        );
        // The old address silent for ROUTE_SILENCE: the vehicle is followed to its new port.
        assert_eq!(
            t.learn(1, addr(2001), 1.9 + ROUTE_SILENCE),
            Learnt::Moved { from: addr(1001) }
        );
        assert_eq!((t.moves(), t.conflicts()), (1, 2));
        assert_eq!(t.route(1), vec![addr(2001)]);
        assert_eq!(t.route(0), vec![addr(2001)]);
    }
}
