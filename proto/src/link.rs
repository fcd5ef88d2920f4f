//! The link emulator's core: what leaves a link direction and when. Pure:
//! time is passed in as a `Duration` since an origin the caller picks.
//!
//! Each pushed packet gets a release time and sits in a heap ordered by
//! (release time, arrival number). Today the release time is arrival plus a
//! constant delay (then, on a serial link, no earlier than the baud rate
//! allows), so order is kept. Faults slot in at `push` without touching the
//! rest: loss drops the packet, duplication pushes it twice, corruption
//! edits the bytes, jitter and reordering change the release time, outages
//! drop by time window, each driven by a per-direction seed in
//! [`DirectionConfig`].

use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::time::Duration;

/// Bits on the wire per byte on an 8N1 serial line (start, 8 data, stop).
pub const BITS_PER_BYTE: u64 = 10;

/// One frame in flight, with the system it is addressed to (0 = all).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Packet {
    /// The frame bytes.
    pub bytes: Vec<u8>,
    /// Destination system id, 0 for broadcast.
    pub target_system: u8,
}

impl From<Vec<u8>> for Packet {
    fn from(bytes: Vec<u8>) -> Self {
        Packet {
            bytes,
            target_system: 0,
        }
    }
}

/// How one direction of the link behaves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DirectionConfig {
    /// Constant one-way delay.
    pub delay: Duration,
    /// Baud rate of a serial hop, whose bytes leave no faster than
    /// `baud / 10` per second. `None` for an unpaced (network) hop.
    pub baud: Option<u32>,
}

/// Releases bytes no faster than a serial line would carry them, because a
/// pseudo-terminal delivers at memory speed whatever baud it is set to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BytePacer {
    baud: u32,
    /// When the line is free again.
    free_at: Duration,
}

impl BytePacer {
    /// A pacer for `baud` bits per second (clamped to at least 1).
    pub fn new(baud: u32) -> Self {
        BytePacer {
            baud: baud.max(1),
            free_at: Duration::ZERO,
        }
    }

    /// Time the line needs for `len` bytes.
    pub fn airtime(&self, len: usize) -> Duration {
        Duration::from_nanos(len as u64 * BITS_PER_BYTE * 1_000_000_000 / self.baud as u64)
    }

    /// Schedule `len` bytes that are ready at `ready`; returns when their last
    /// byte has left the line.
    pub fn schedule(&mut self, ready: Duration, len: usize) -> Duration {
        let start = ready.max(self.free_at);
        self.free_at = start + self.airtime(len);
        self.free_at
    }
}

/// A packet whose release time has come.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Released {
    /// The packet.
    pub packet: Packet,
    /// When it was due (compare with the actual time to measure lateness).
    pub due: Duration,
}

/// One direction of the link: packets in, packets out after the delay.
#[derive(Debug)]
pub struct DelayLine {
    config: DirectionConfig,
    pacer: Option<BytePacer>,
    heap: BinaryHeap<Reverse<(Duration, u64, PacketOrd)>>,
    next_seq: u64,
}

/// Heap entries compare by (due, seq) only; the wrapper keeps packet bytes
/// out of the ordering.
#[derive(Debug)]
struct PacketOrd(Packet);
impl PartialEq for PacketOrd {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}
impl Eq for PacketOrd {}
impl PartialOrd for PacketOrd {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for PacketOrd {
    fn cmp(&self, _: &Self) -> std::cmp::Ordering {
        std::cmp::Ordering::Equal
    }
}

impl DelayLine {
    /// An empty line with the given behaviour.
    pub fn new(config: DirectionConfig) -> Self {
        DelayLine {
            config,
            pacer: config.baud.map(BytePacer::new),
            heap: BinaryHeap::new(),
            next_seq: 0,
        }
    }

    /// The behaviour this line was built with.
    pub fn config(&self) -> DirectionConfig {
        self.config
    }

    /// A packet arrived at `now`; returns its release time.
    pub fn push(&mut self, now: Duration, packet: impl Into<Packet>) -> Duration {
        let packet = packet.into();
        let mut due = now + self.config.delay;
        if let Some(p) = &mut self.pacer {
            due = p.schedule(due, packet.bytes.len());
        }
        self.heap
            .push(Reverse((due, self.next_seq, PacketOrd(packet))));
        self.next_seq += 1;
        due
    }

    /// When the next packet is due, if any is waiting.
    pub fn next_due(&self) -> Option<Duration> {
        self.heap.peek().map(|Reverse((due, _, _))| *due)
    }

    /// The next packet whose release time is at or before `now`.
    pub fn pop_due(&mut self, now: Duration) -> Option<Released> {
        if self.next_due()? > now {
            return None;
        }
        self.heap
            .pop()
            .map(|Reverse((due, _, p))| Released { packet: p.0, due })
    }

    /// Packets waiting.
    pub fn len(&self) -> usize {
        self.heap.len()
    }

    /// True when nothing is waiting.
    pub fn is_empty(&self) -> bool {
        self.heap.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    fn line(delay_ms: u64, baud: Option<u32>) -> DelayLine {
        DelayLine::new(DirectionConfig {
            delay: Duration::from_millis(delay_ms),
            baud,
        })
    }

    #[test]
    fn releases_after_delay_in_order() {
        let mut l = line(100, None);
        assert_eq!(l.push(Duration::ZERO, vec![1]), 100 * MS);
        l.push(MS, vec![2]);
        l.push(MS, vec![3]);
        assert_eq!(l.pop_due(99 * MS), None);
        assert_eq!(l.next_due(), Some(100 * MS));
        let r = l.pop_due(100 * MS).unwrap();
        assert_eq!((r.packet.bytes, r.due), (vec![1], 100 * MS));
        assert_eq!(l.pop_due(100 * MS), None);
        // Late polling releases everything due, still in arrival order.
        let out: Vec<_> = std::iter::from_fn(|| l.pop_due(500 * MS))
            .map(|r| r.packet.bytes[0])
            .collect();
        assert_eq!(out, vec![2, 3]);
        assert!(l.is_empty());
    }

    #[test]
    fn zero_delay_is_immediate() {
        let mut l = line(0, None);
        l.push(5 * MS, vec![7]);
        assert_eq!(l.pop_due(5 * MS).unwrap().packet.bytes, vec![7]);
    }

    #[test]
    fn pacer_holds_bytes_to_the_baud_rate() {
        // 1000 baud = 100 bytes/s = 10 ms per byte.
        let mut l = line(0, Some(1000));
        assert_eq!(l.push(Duration::ZERO, vec![0; 10]), 100 * MS);
        // Ready at once, but the line is busy until 100 ms.
        assert_eq!(l.push(MS, vec![0; 1]), 110 * MS);
        // After an idle gap the line starts fresh.
        assert_eq!(l.push(500 * MS, vec![0; 2]), 520 * MS);
    }

    #[test]
    fn pacer_airtime_at_57600() {
        let p = BytePacer::new(57600);
        // 280 bytes * 10 bits / 57600 = 48.61 ms
        assert_eq!(p.airtime(280).as_micros(), 48611);
    }
}
