//! Where the ground station's frames go: the one owner of routing. A run has one or more
//! links (transports, or the network world's simulated lines), each serving any number of
//! vehicles. A vehicle is reached over the link it was configured on, or else over the link
//! (and, on a shared socket, the peer address) its last accepted frame came from. Routes are
//! learnt only from frames the ground-station core accepted, so a forged frame cannot
//! redirect a vehicle's setpoints. The transports themselves do not route: they send where
//! they are told.

use std::collections::BTreeMap;
use std::net::SocketAddr;

/// Where on a link a frame goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Dest {
    /// The link's one fixed peer (`udpout`, `tcpout`, serial, a simulated line).
    Remote,
    /// This peer of a shared socket (`udpin`, `tcpin`).
    Peer(SocketAddr),
}

/// One frame's destination: a link and where on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Route {
    /// Index of the link.
    pub link: usize,
    /// Where on the link.
    pub dest: Dest,
}

/// Routing by system id over a fixed set of links.
#[derive(Debug, Clone)]
pub struct Router {
    links: usize,
    configured: BTreeMap<u8, usize>,
    /// Learnt from accepted frames: the link, and the peer address when the link told one.
    learnt: BTreeMap<u8, Route>,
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
        }
    }

    /// Whether a frame claiming `sysid` may be taken from `link`: a vehicle configured on one
    /// link is refused on any other (`wrong_sender`), since anyone can claim any id.
    pub fn admits(&self, sysid: u8, link: usize) -> bool {
        self.configured.get(&sysid).is_none_or(|&c| c == link)
    }

    /// Learns from a frame of `sysid` that the core accepted, received on `link` from `from`
    /// (the peer address on a shared socket, `None` on a point-to-point link).
    pub fn learn(&mut self, sysid: u8, link: usize, from: Option<SocketAddr>) {
        let dest = from.map_or(Dest::Remote, Dest::Peer);
        self.learnt.insert(sysid, Route { link, dest });
    }

    /// Where a frame for `target_system` goes. Broadcast (0) goes once to every distinct
    /// known peer of every link, or to a link's fixed peer while it has taught no peer. A
    /// known vehicle gets it where it was last heard; a vehicle not heard from yet gets it
    /// over its configured link's fixed peer, or, unconfigured, over every link's.
    pub fn routes(&self, target_system: u8) -> Vec<Route> {
        if target_system != 0 {
            if let Some(r) = self.learnt.get(&target_system) {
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
                .filter(|r| r.link == link)
                .map(|r| r.dest)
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
        r.learn(2, 0, Some(addr(5000)));
        r.learn(3, 0, Some(addr(5000)));
        r.learn(1, 0, Some(addr(6000)));
        assert_eq!(r.routes(2)[0].dest, Dest::Peer(addr(5000)));
        // A vehicle that restarts from a new port is followed there.
        r.learn(2, 0, Some(addr(5001)));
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
        r.learn(2, 1, None);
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
