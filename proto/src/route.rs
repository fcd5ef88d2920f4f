//! Routing by system id for one socket that serves many vehicles.
//!
//! rust-mavlink's `udpin` answers only the last peer it heard from; a ground
//! station or link emulator serving a fleet needs each vehicle's own address.
//! Transports do not route: their users keep this table, learn it from the
//! source addresses `Transport::recv` reports (from every frame, or only from
//! frames they accepted), and hand `route(target)` to
//! `TransportSender::send_to` as `Dest::Peers`.

use std::collections::BTreeMap;
use std::net::SocketAddr;

/// `sysid -> SocketAddr`, learnt by its owner from received frames.
#[derive(Debug, Clone, Default)]
pub struct PeerTable {
    peers: BTreeMap<u8, SocketAddr>,
}

impl PeerTable {
    /// An empty table.
    pub fn new() -> Self {
        Self::default()
    }

    /// Record that `sysid` speaks from `addr`. A vehicle that restarts from a
    /// new port simply overwrites its old entry. Returns true when the entry
    /// is new or changed.
    pub fn learn(&mut self, sysid: u8, addr: SocketAddr) -> bool {
        self.peers.insert(sysid, addr) != Some(addr)
    }

    /// Where a frame for `target_system` goes: that system's address, or for
    /// target 0 (broadcast) every distinct known address. Unknown targets get
    /// nothing: sending a vehicle's commands to its neighbours would be worse
    /// than dropping them.
    pub fn route(&self, target_system: u8) -> Vec<SocketAddr> {
        if target_system == 0 {
            let mut all: Vec<SocketAddr> = self.peers.values().copied().collect();
            all.sort();
            all.dedup();
            all
        } else {
            self.peers
                .get(&target_system)
                .copied()
                .into_iter()
                .collect()
        }
    }

    /// The address `sysid` was last heard from.
    pub fn get(&self, sysid: u8) -> Option<SocketAddr> {
        self.peers.get(&sysid).copied()
    }

    /// Forget every system that speaks from `addr` (e.g. a closed TCP client).
    pub fn forget_addr(&mut self, addr: SocketAddr) {
        self.peers.retain(|_, a| *a != addr);
    }

    /// Known `(sysid, addr)` pairs in system id order.
    pub fn iter(&self) -> impl Iterator<Item = (u8, SocketAddr)> + '_ {
        self.peers.iter().map(|(s, a)| (*s, *a))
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
        assert!(t.learn(1, addr(1001)));
        assert!(t.learn(2, addr(1002)));
        assert!(!t.learn(2, addr(1002)));
        // Two components of one vehicle share an address: broadcast sends once.
        t.learn(3, addr(1002));
        assert_eq!(t.route(1), vec![addr(1001)]);
        assert_eq!(t.route(2), vec![addr(1002)]);
        assert_eq!(t.route(0), vec![addr(1001), addr(1002)]);
        assert!(t.route(9).is_empty());
    }

    #[test]
    fn restart_from_new_port_replaces_entry() {
        let mut t = PeerTable::new();
        t.learn(1, addr(1001));
        assert!(t.learn(1, addr(2001)));
        assert_eq!(t.route(1), vec![addr(2001)]);
        assert_eq!(t.route(0), vec![addr(2001)]);
        t.forget_addr(addr(2001));
        assert!(t.is_empty());
    }
}
