//! The link emulator's core: what leaves a link direction and when. Pure:
//! time is passed in as a `Duration` since an origin the caller picks, and
//! every random decision comes from a seeded generator held here.
//!
//! [`DelayLine`] gives each pushed packet a release time and keeps it in a
//! map ordered by (release time, arrival number): arrival plus a constant
//! delay, then, on a serial link, no earlier than the baud rate allows.
//!
//! [`FaultyLine`] wraps a `DelayLine` with the faults of [`FaultConfig`]:
//! scheduled outages, random and Gilbert-Elliott (bursty) loss, duplication,
//! single-bit corruption, jitter and reordering, each drawn from a
//! per-direction xoshiro256** generator (see [`Direction::seed`]). Every
//! arrival draws the same fixed number of variates whatever is configured,
//! so the same seed and arrivals give the same decisions, and switching one
//! fault on or off leaves the decisions of the others unchanged. With no
//! fault configured it behaves exactly as the bare `DelayLine`.
//! `docs/faults.md` is the user-facing description.

use rand_xoshiro::rand_core::{Rng, SeedableRng};
use std::collections::BTreeMap;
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
    /// Waiting packets by (release time, arrival number): the arrival number
    /// makes every key unique and keeps arrival order among equal times.
    queue: BTreeMap<(Duration, u64), Packet>,
    next_seq: u64,
}

impl DelayLine {
    /// An empty line with the given behaviour.
    pub fn new(config: DirectionConfig) -> Self {
        DelayLine {
            config,
            pacer: config.baud.map(BytePacer::new),
            queue: BTreeMap::new(),
            next_seq: 0,
        }
    }

    /// The behaviour this line was built with.
    pub fn config(&self) -> DirectionConfig {
        self.config
    }

    /// A packet arrived at `now`; returns its release time.
    pub fn push(&mut self, now: Duration, packet: impl Into<Packet>) -> Duration {
        self.push_ready(now + self.config.delay, packet)
    }

    /// A packet that is ready to go at `ready` (its delay already applied,
    /// e.g. by a [`FaultyLine`] that jittered it); returns its release time,
    /// which a serial pacer may push later still.
    pub fn push_ready(&mut self, ready: Duration, packet: impl Into<Packet>) -> Duration {
        let packet = packet.into();
        let mut due = ready;
        if let Some(p) = &mut self.pacer {
            due = p.schedule(due, packet.bytes.len());
        }
        self.queue.insert((due, self.next_seq), packet);
        self.next_seq += 1;
        due
    }

    /// When the next packet is due, if any is waiting.
    pub fn next_due(&self) -> Option<Duration> {
        self.queue.first_key_value().map(|((due, _), _)| *due)
    }

    /// The next packet whose release time is at or before `now`.
    pub fn pop_due(&mut self, now: Duration) -> Option<Released> {
        if self.next_due()? > now {
            return None;
        }
        let ((due, _), packet) = self.queue.pop_first()?;
        Some(Released { packet, due })
    }

    /// Packets waiting.
    pub fn len(&self) -> usize {
        self.queue.len()
    }

    /// True when nothing is waiting.
    pub fn is_empty(&self) -> bool {
        self.queue.is_empty()
    }
}

/// Which way a frame travels; each direction has its own generator, so the
/// faults of one never depend on the traffic of the other.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Direction {
    /// Side a (ground station) to side b (vehicles).
    Down,
    /// Side b (vehicles) to side a (ground station).
    Up,
}

impl Direction {
    /// The generator seed of this direction for the emulator seed `seed`:
    /// `seed` XOR a constant per direction (SplitMix64 then spreads it).
    pub fn seed(self, seed: u64) -> u64 {
        seed ^ match self {
            Direction::Down => 0x646f_776e_646f_776e, // "down"
            Direction::Up => 0x7570_7570_7570_7570,   // "upup"
        }
    }

    /// `"down"` or `"up"`, as in the CLI flag suffixes and the STATS line.
    pub fn name(self) -> &'static str {
        match self {
            Direction::Down => "down",
            Direction::Up => "up",
        }
    }
}

/// Gilbert-Elliott bursty loss, as netem's `loss gemodel p r 1-h 1-k`. All
/// values are percentages per packet.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GilbertElliott {
    /// Probability of moving from the good to the bad state (`p`).
    pub p: f64,
    /// Probability of moving from the bad to the good state (`r`); bursts
    /// last `100 / r` packets on average.
    pub r: f64,
    /// Loss probability in the bad state (`1-h`).
    pub loss_bad: f64,
    /// Loss probability in the good state (`1-k`).
    pub loss_good: f64,
}

/// A window `[start, end)` of time since the origin during which every
/// arriving frame is dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Outage {
    /// First instant of the outage.
    pub start: Duration,
    /// First instant after it.
    pub end: Duration,
}

impl Outage {
    /// True when `t` falls in the window.
    pub fn contains(&self, t: Duration) -> bool {
        self.start <= t && t < self.end
    }
}

/// The faults of one direction. Percentages are in 0..=100; the default is
/// no fault at all.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FaultConfig {
    /// Independent loss probability per frame, percent (netem `loss`).
    pub loss: f64,
    /// Bursty loss on top of `loss`, if any (netem `loss gemodel`).
    pub gilbert_elliott: Option<GilbertElliott>,
    /// Extra delay drawn uniformly in `[-jitter, +jitter]` around the
    /// constant delay (netem `delay D J distribution uniform`; netem's
    /// default is normal, but uniform bounds the delay, which tests rely
    /// on); a release never comes before the arrival.
    pub jitter: Duration,
    /// Let jitter reorder frames as netem does; when false a frame is never
    /// released before the one that arrived before it.
    pub jitter_reorder: bool,
    /// Probability that a frame is released twice, percent (netem `duplicate`).
    pub duplicate: f64,
    /// Probability that a frame skips the delay and jitter and is released
    /// at its arrival, overtaking every frame still waiting, percent (netem
    /// `reorder P% gap 1`).
    pub reorder: f64,
    /// Probability that one random bit of one random byte is flipped,
    /// percent (netem `corrupt`).
    pub corrupt: f64,
    /// Windows during which every arriving frame is dropped.
    pub outages: Vec<Outage>,
    /// When set, the random faults (loss, bursts, jitter, duplication, reordering,
    /// corruption) hit only frames arriving in this window; outside it the line is a plain
    /// delay. Lets a run show the formation before, during and after a bad spell. The
    /// generator draws for every frame either way, so decisions inside the window do not
    /// depend on it.
    pub active: Option<Outage>,
    /// A delay that moves with time (seconds since the line's origin), used instead of the
    /// line's constant delay when set ([`crate::profile`]).
    pub delay_profile: Option<crate::profile::DelayProfile>,
}

/// Why a [`FaultConfig`] is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FaultError {
    /// A probability is not a percentage in 0..=100 (or is not a number).
    #[error("{field} must be a percentage in 0..=100, got {value}")]
    Percent {
        /// The offending field, e.g. `loss` or `gilbert_elliott.r`.
        field: &'static str,
        /// The value given.
        value: f64,
    },
    /// An outage window does not start before it ends.
    #[error("outage must start before it ends, got {start:?}..{end:?}")]
    EmptyOutage {
        /// Start of the window.
        start: Duration,
        /// End of the window.
        end: Duration,
    },
}

impl FaultConfig {
    /// Check every percentage and outage window.
    pub fn validate(&self) -> Result<(), FaultError> {
        let mut pcts = vec![
            ("loss", self.loss),
            ("duplicate", self.duplicate),
            ("reorder", self.reorder),
            ("corrupt", self.corrupt),
        ];
        if let Some(ge) = &self.gilbert_elliott {
            pcts.extend([
                ("gilbert_elliott.p", ge.p),
                ("gilbert_elliott.r", ge.r),
                ("gilbert_elliott.loss_bad", ge.loss_bad),
                ("gilbert_elliott.loss_good", ge.loss_good),
            ]);
        }
        for (field, value) in pcts {
            // Written so that NaN fails too.
            if !(0.0..=100.0).contains(&value) {
                return Err(FaultError::Percent { field, value });
            }
        }
        for o in &self.outages {
            if o.start >= o.end {
                return Err(FaultError::EmptyOutage {
                    start: o.start,
                    end: o.end,
                });
            }
        }
        Ok(())
    }

    /// True when nothing is configured, i.e. the line is a plain delay.
    pub fn is_none(&self) -> bool {
        *self == FaultConfig::default()
    }
}

/// Exact counts of what a [`FaultyLine`] did. Once nothing is pending,
/// `received + duplicated == released + dropped_random + dropped_burst +
/// dropped_outage + pending`, and `corrupted` of the released frames carry
/// a flipped bit.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FaultStats {
    /// Frames pushed in.
    pub received: u64,
    /// Frames (copies included) that left the line.
    pub released: u64,
    /// Frames dropped by independent loss.
    pub dropped_random: u64,
    /// Frames dropped by Gilbert-Elliott loss.
    pub dropped_burst: u64,
    /// Frames dropped because they arrived during an outage.
    pub dropped_outage: u64,
    /// Extra copies queued by duplication.
    pub duplicated: u64,
    /// Frames that skipped the delay to overtake those waiting.
    pub reordered: u64,
    /// Copies queued with a flipped bit (a duplicated corrupted frame
    /// counts twice, so this matches what the receivers reject).
    pub corrupted: u64,
    /// Frames whose release time got a non-zero jitter offset.
    pub jittered: u64,
}

impl FaultStats {
    /// The counters by name, in a fixed order (the keys of the STATS line).
    pub fn fields(&self) -> [(&'static str, u64); 9] {
        [
            ("received", self.received),
            ("released", self.released),
            ("dropped_random", self.dropped_random),
            ("dropped_burst", self.dropped_burst),
            ("dropped_outage", self.dropped_outage),
            ("duplicated", self.duplicated),
            ("reordered", self.reordered),
            ("corrupted", self.corrupted),
            ("jittered", self.jittered),
        ]
    }
}

/// Why a frame was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DropCause {
    /// It arrived during an outage window.
    Outage,
    /// Independent loss.
    Random,
    /// Gilbert-Elliott loss.
    Burst,
}

/// The bit a corruption flipped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BitFlip {
    /// Index of the byte in the frame.
    pub byte: usize,
    /// Bit in that byte, 0 = least significant.
    pub bit: u8,
}

/// What a [`FaultyLine`] decided for one arrival.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Decision {
    /// Set when the frame was dropped; then nothing else applies.
    pub dropped: Option<DropCause>,
    /// Released twice.
    pub duplicated: bool,
    /// Skipped the delay.
    pub reordered: bool,
    /// The bit flipped, if corrupted.
    pub corrupted: Option<BitFlip>,
    /// The jitter offset applied, in nanoseconds (0 if none).
    pub jitter_ns: i64,
    /// Release time of the (first copy of the) frame, `None` if dropped.
    pub due: Option<Duration>,
}

/// xoshiro256** (Blackman and Vigna), seeded through SplitMix64 as its authors recommend
/// (`seed_from_u64`): small, fast, and good enough for fault decisions.
type Xoshiro256 = rand_xoshiro::Xoshiro256StarStar;

/// True with probability `pct` percent for a uniform `x`: the top 53 bits
/// as a fraction in [0, 1), so 0 % never and 100 % always hits.
fn hit(x: u64, pct: f64) -> bool {
    ((x >> 11) as f64 / (1u64 << 53) as f64) < pct / 100.0
}

/// A uniform integer in `0..n` from a uniform `x` (multiply-shift, whose
/// bias is below 2^-50 for the sizes used here).
fn below(x: u64, n: u64) -> u64 {
    ((x as u128 * n as u128) >> 64) as u64
}

/// A jitter offset uniform in `[-jitter, +jitter]`, whole nanoseconds, from
/// a uniform `x`.
fn jitter_offset(x: u64, jitter: Duration) -> i64 {
    let j = jitter.as_nanos().min(i64::MAX as u128 / 4) as i64;
    below(x, 2 * j as u64 + 1) as i64 - j
}

/// `base` moved by `offset_ns`, no earlier than zero.
fn shifted(base: Duration, offset_ns: i64) -> Duration {
    if offset_ns >= 0 {
        base + Duration::from_nanos(offset_ns as u64)
    } else {
        base.saturating_sub(Duration::from_nanos(offset_ns.unsigned_abs()))
    }
}

/// The variates one arrival consumes, always all of them, in this order.
struct Draws {
    ge_loss: u64,
    ge_step: u64,
    loss: u64,
    duplicate: u64,
    reorder: u64,
    corrupt: u64,
    corrupt_where: u64,
    jitter: u64,
}

/// One direction of the link with faults: a [`DelayLine`] behind the
/// decisions of a [`FaultConfig`].
///
/// For each arrival, in order: all variates are drawn; the Gilbert-Elliott
/// chain decides loss in its current state and then steps; the frame is
/// dropped if it arrived in an outage, else if independent loss hits, else
/// if the chain lost it; a surviving frame may get one bit flipped, is
/// released at arrival if selected for reordering, else after the delay
/// plus jitter (no earlier than the previous frame's release unless
/// `jitter_reorder`), and is queued once more, identical and at the same
/// time, if duplicated.
#[derive(Debug)]
pub struct FaultyLine {
    line: DelayLine,
    faults: FaultConfig,
    rng: Xoshiro256,
    /// Gilbert-Elliott state: true in the bad state. Starts good, as netem.
    ge_bad: bool,
    /// Latest release time given to a frame not selected for reordering,
    /// for keeping order under jitter.
    last_ready: Duration,
    stats: FaultStats,
}

impl FaultyLine {
    /// A line with `config`'s delay and pacing and `faults`, drawing from a
    /// generator seeded with `seed` (use [`Direction::seed`]).
    pub fn new(
        config: DirectionConfig,
        faults: FaultConfig,
        seed: u64,
    ) -> Result<Self, FaultError> {
        faults.validate()?;
        Ok(FaultyLine {
            line: DelayLine::new(config),
            faults,
            rng: Xoshiro256::seed_from_u64(seed),
            ge_bad: false,
            last_ready: Duration::ZERO,
            stats: FaultStats::default(),
        })
    }

    /// The delay and pacing.
    pub fn config(&self) -> DirectionConfig {
        self.line.config()
    }

    /// The faults.
    pub fn faults(&self) -> &FaultConfig {
        &self.faults
    }

    /// What the line has done so far.
    pub fn stats(&self) -> FaultStats {
        self.stats
    }

    fn draw(&mut self) -> Draws {
        let mut n = || self.rng.next_u64();
        Draws {
            ge_loss: n(),
            ge_step: n(),
            loss: n(),
            duplicate: n(),
            reorder: n(),
            corrupt: n(),
            corrupt_where: n(),
            jitter: n(),
        }
    }

    /// A frame arrived at `now`: decide its fate, queue what survives, and
    /// say what was decided.
    pub fn push(&mut self, now: Duration, packet: impl Into<Packet>) -> Decision {
        let mut packet = packet.into();
        let d = self.draw();
        self.stats.received += 1;
        // Outside the active window every random fault is off (the draws are still made).
        let active = self.faults.active.as_ref().is_none_or(|w| w.contains(now));
        // The chain steps on every arrival, outages included, so its state
        // depends only on the arrival count.
        let burst_lost = self.step_gilbert_elliott(&d) && active;
        if let Some(cause) = self.drop_cause(now, &d, active, burst_lost) {
            return Decision {
                dropped: Some(cause),
                ..Decision::default()
            };
        }
        let f = &self.faults;
        let mut decision = Decision {
            duplicated: active && hit(d.duplicate, f.duplicate),
            reordered: active && hit(d.reorder, f.reorder),
            corrupted: self.corrupt(&d, active, &mut packet),
            ..Decision::default()
        };
        let (ready, jitter_ns) = self.ready_time(now, &d, active, decision.reordered);
        decision.jitter_ns = jitter_ns;
        decision.due = Some(self.queue(ready, packet, &decision));
        decision
    }

    /// Whether the Gilbert-Elliott chain loses this frame in its current
    /// state; then the chain steps. False without a chain.
    fn step_gilbert_elliott(&mut self, d: &Draws) -> bool {
        let Some(ge) = &self.faults.gilbert_elliott else {
            return false;
        };
        let (loss, leave) = if self.ge_bad {
            (ge.loss_bad, ge.r)
        } else {
            (ge.loss_good, ge.p)
        };
        let lost = hit(d.ge_loss, loss);
        if hit(d.ge_step, leave) {
            self.ge_bad = !self.ge_bad;
        }
        lost
    }

    /// The first cause, in this order, that drops a frame arriving at `now`, counted.
    fn drop_cause(
        &mut self,
        now: Duration,
        d: &Draws,
        active: bool,
        burst_lost: bool,
    ) -> Option<DropCause> {
        let s = &mut self.stats;
        let (cause, count) = if self.faults.outages.iter().any(|o| o.contains(now)) {
            (DropCause::Outage, &mut s.dropped_outage)
        } else if active && hit(d.loss, self.faults.loss) {
            (DropCause::Random, &mut s.dropped_random)
        } else if burst_lost {
            (DropCause::Burst, &mut s.dropped_burst)
        } else {
            return None;
        };
        *count += 1;
        Some(cause)
    }

    /// Flips one bit of `packet` if corruption is `active` and hits it.
    fn corrupt(&self, d: &Draws, active: bool, packet: &mut Packet) -> Option<BitFlip> {
        if !active || !hit(d.corrupt, self.faults.corrupt) || packet.bytes.is_empty() {
            return None;
        }
        // The byte comes from the high bits (multiply-shift), the bit from
        // the low three, so the two are independent.
        let flip = BitFlip {
            byte: below(d.corrupt_where, packet.bytes.len() as u64) as usize,
            bit: (d.corrupt_where & 7) as u8,
        };
        packet.bytes[flip.byte] ^= 1 << flip.bit;
        Some(flip)
    }

    /// When a surviving frame that arrived at `now` is ready to leave, and
    /// the jitter offset it got [ns]: at once if reordered, else after the
    /// delay and jitter, never before the arrival, and no earlier than the
    /// frames before it unless `jitter_reorder`.
    fn ready_time(
        &mut self,
        now: Duration,
        d: &Draws,
        active: bool,
        reordered: bool,
    ) -> (Duration, i64) {
        if reordered {
            return (now, 0);
        }
        let f = &self.faults;
        let offset = if active && !f.jitter.is_zero() {
            jitter_offset(d.jitter, f.jitter)
        } else {
            0
        };
        let delay = match &f.delay_profile {
            Some(p) => Duration::from_secs_f64(p.at(now.as_secs_f64())),
            None => self.line.config().delay,
        };
        let mut ready = shifted(now + delay, offset).max(now);
        // Kept behind any jittered frame before it even outside the active
        // window, so leaving the window never reorders.
        if !f.jitter_reorder {
            ready = ready.max(self.last_ready);
        }
        self.last_ready = self.last_ready.max(ready);
        (ready, offset)
    }

    /// Count what was decided for a surviving frame and queue it, twice if
    /// duplicated; returns the release time of the first copy.
    fn queue(&mut self, ready: Duration, packet: Packet, decision: &Decision) -> Duration {
        let copy = decision.duplicated.then(|| packet.clone());
        let s = &mut self.stats;
        s.jittered += (decision.jitter_ns != 0) as u64;
        s.reordered += decision.reordered as u64;
        s.duplicated += decision.duplicated as u64;
        if decision.corrupted.is_some() {
            s.corrupted += 1 + copy.is_some() as u64;
        }
        let first = self.line.push_ready(ready, packet);
        if let Some(copy) = copy {
            self.line.push_ready(ready, copy);
        }
        first
    }

    /// When the next frame is due, if any is waiting.
    pub fn next_due(&self) -> Option<Duration> {
        self.line.next_due()
    }

    /// The next frame whose release time is at or before `now`.
    pub fn pop_due(&mut self, now: Duration) -> Option<Released> {
        let r = self.line.pop_due(now)?;
        self.stats.released += 1;
        Some(r)
    }

    /// Frames waiting.
    pub fn len(&self) -> usize {
        self.line.len()
    }

    /// True when nothing is waiting.
    pub fn is_empty(&self) -> bool {
        self.line.is_empty()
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

    // ---- faults ----

    fn faulty(delay_ms: u64, faults: FaultConfig, seed: u64) -> FaultyLine {
        FaultyLine::new(
            DirectionConfig {
                delay: Duration::from_millis(delay_ms),
                baud: None,
            },
            faults,
            seed,
        )
        .unwrap()
    }

    /// A small frame whose bytes tell its arrival number.
    fn frame(i: u32) -> Vec<u8> {
        let mut v = vec![0xfd, 9, 0, 0, 0, 255, 190, 0, 0, 0];
        v.extend_from_slice(&i.to_le_bytes());
        v
    }

    /// Push `n` frames 1 ms apart and return the decisions.
    fn run(l: &mut FaultyLine, n: u32) -> Vec<Decision> {
        (0..n).map(|i| l.push(MS * i, frame(i))).collect()
    }

    fn drain(l: &mut FaultyLine) -> Vec<Released> {
        std::iter::from_fn(|| l.pop_due(Duration::MAX)).collect()
    }

    /// |count - n p| within 4 standard deviations of a binomial(n, p): a
    /// correct generator fails this about once in 16000 runs, and the seeds
    /// are fixed, so a pass is permanent.
    fn assert_binomial(count: u64, n: u64, pct: f64) {
        let p = pct / 100.0;
        let sigma = (n as f64 * p * (1.0 - p)).sqrt();
        let dev = (count as f64 - n as f64 * p).abs();
        assert!(
            dev <= 4.0 * sigma,
            "{count} of {n} at {pct}%: off by {dev:.1}, 4 sigma = {:.1}",
            4.0 * sigma
        );
    }

    const N: u32 = 10_000;

    #[test]
    fn random_loss_rate_within_4_sigma() {
        for seed in 1..=5 {
            let mut l = faulty(
                10,
                FaultConfig {
                    loss: 10.0,
                    ..Default::default()
                },
                seed,
            );
            let d = run(&mut l, N);
            let lost = d
                .iter()
                .filter(|d| d.dropped == Some(DropCause::Random))
                .count() as u64;
            assert_eq!(lost, l.stats().dropped_random);
            assert_binomial(lost, N as u64, 10.0);
            assert_eq!(drain(&mut l).len() as u64, N as u64 - lost);
        }
    }

    /// Lengths of the runs of consecutive losses.
    fn bursts(d: &[Decision]) -> Vec<usize> {
        let mut out = Vec::new();
        let mut run = 0;
        for x in d {
            if x.dropped.is_some() {
                run += 1;
            } else if run > 0 {
                out.push(run);
                run = 0;
            }
        }
        out
    }

    #[test]
    fn gilbert_elliott_loss_comes_in_bursts() {
        // Bad state loses everything, good state nothing: bursts are the bad
        // state's sojourns, geometric with mean 1/r = 4 packets, and the
        // loss rate is p / (p + r) = 1/6.
        let ge = GilbertElliott {
            p: 5.0,
            r: 25.0,
            loss_bad: 100.0,
            loss_good: 0.0,
        };
        let mut l = faulty(
            0,
            FaultConfig {
                gilbert_elliott: Some(ge),
                ..Default::default()
            },
            7,
        );
        let d = run(&mut l, N);
        let b = bursts(&d);
        let lost: usize = b.iter().sum();
        assert_eq!(lost as u64, l.stats().dropped_burst);
        let mean = lost as f64 / b.len() as f64;
        // Geometric sd sqrt(1-r)/r = 3.46 over ~400 bursts: se 0.17, so 4
        // sigma is 0.7.
        assert!(
            (mean - 4.0).abs() < 0.7,
            "mean burst {mean:.2} over {}",
            b.len()
        );
        let rate = lost as f64 / N as f64;
        assert!((rate - 1.0 / 6.0).abs() < 0.04, "loss rate {rate:.3}");

        // Independent loss at the same rate gives bursts of ~1/(1-1/6) = 1.2.
        let mut l = faulty(
            0,
            FaultConfig {
                loss: 100.0 / 6.0,
                ..Default::default()
            },
            7,
        );
        let b = bursts(&run(&mut l, N));
        let mean = b.iter().sum::<usize>() as f64 / b.len() as f64;
        assert!(mean < 1.5, "independent loss is not bursty: {mean:.2}");
    }

    fn everything() -> FaultConfig {
        FaultConfig {
            loss: 5.0,
            gilbert_elliott: Some(GilbertElliott {
                p: 2.0,
                r: 30.0,
                loss_bad: 80.0,
                loss_good: 1.0,
            }),
            jitter: 20 * MS,
            jitter_reorder: true,
            duplicate: 5.0,
            reorder: 10.0,
            corrupt: 5.0,
            outages: vec![Outage {
                start: 300 * MS,
                end: 400 * MS,
            }],
            active: None,
            delay_profile: None,
        }
    }

    #[test]
    fn a_delay_profile_delays_each_frame_by_its_arrival_time_and_keeps_order() {
        let profile = crate::profile::DelayProfile::parse("step:0=0.4,1=0.8,2=0.1").unwrap();
        let mut l = faulty(
            400,
            FaultConfig {
                delay_profile: Some(profile),
                ..FaultConfig::default()
            },
            1,
        );
        let due = |l: &mut FaultyLine, at_ms: u32| l.push(at_ms * MS, vec![0u8]).due.unwrap();
        assert_eq!(due(&mut l, 500), 900 * MS);
        assert_eq!(due(&mut l, 1500), 2300 * MS);
        // The delay drops to 0.1 s at 2 s: a frame sent then waits behind the one before.
        assert_eq!(due(&mut l, 2000), 2300 * MS);
        assert_eq!(due(&mut l, 2500), 2600 * MS);
    }

    #[test]
    fn same_seed_same_decisions_different_seed_different() {
        let go = |seed| {
            let mut l = faulty(100, everything(), seed);
            let d = run(&mut l, 2000);
            let out: Vec<_> = drain(&mut l)
                .into_iter()
                .map(|r| (r.due, r.packet.bytes))
                .collect();
            (d, out, l.stats())
        };
        assert_eq!(go(42), go(42));
        assert_ne!(go(42).0, go(43).0);
        // The directions of one emulator seed draw differently.
        assert_ne!(go(Direction::Down.seed(1)).0, go(Direction::Up.seed(1)).0);
    }

    /// FNV-1a over what a line decided and released, to pin the decisions of a seed.
    fn fingerprint(decisions: &[Decision], out: &[Released]) -> u64 {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |v: u64| {
            for b in v.to_le_bytes() {
                h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
            }
        };
        for d in decisions {
            eat(d.dropped.map_or(0, |c| c as u64 + 1));
            eat(d.duplicated as u64 | (d.reordered as u64) << 1);
            eat(d
                .corrupted
                .map_or(u64::MAX, |f| (f.byte as u64) << 3 | f.bit as u64));
            eat(d.jitter_ns as u64);
            eat(d.due.map_or(u64::MAX, |t| t.as_nanos() as u64));
        }
        for r in out {
            eat(r.due.as_nanos() as u64);
            r.packet.bytes.iter().for_each(|&b| eat(b as u64));
        }
        h
    }

    #[test]
    fn a_seed_gives_the_decisions_it_always_gave() {
        // Pinned values: a change to how an arrival draws or decides shows up here, even
        // when it is still deterministic.
        let ordered = FaultConfig {
            jitter_reorder: false,
            active: Some(Outage {
                start: 200 * MS,
                end: 1500 * MS,
            }),
            ..everything()
        };
        for (faults, want) in [
            (
                everything(),
                (
                    0x2785_a72a_bec9_ae5b,
                    [2000, 1771, 99, 117, 100, 87, 180, 81, 1504],
                ),
            ),
            (
                ordered,
                (
                    0x40db_c388_a501_0b89,
                    [2000, 1800, 68, 84, 100, 52, 114, 58, 934],
                ),
            ),
        ] {
            let mut l = faulty(100, faults, 42);
            let d = run(&mut l, 2000);
            let out = drain(&mut l);
            // The counters in `FaultStats::fields` order.
            let counts = l.stats().fields().map(|(_, v)| v);
            assert_eq!((fingerprint(&d, &out), counts), want);
        }
    }

    #[test]
    fn switching_one_fault_leaves_the_others_decisions_alone() {
        let loss_only = FaultConfig {
            loss: 20.0,
            ..Default::default()
        };
        let with_corruption = FaultConfig {
            corrupt: 50.0,
            duplicate: 50.0,
            ..loss_only.clone()
        };
        let a = run(&mut faulty(10, loss_only, 9), 1000);
        let b = run(&mut faulty(10, with_corruption, 9), 1000);
        let lost = |d: &[Decision]| d.iter().map(|d| d.dropped).collect::<Vec<_>>();
        assert_eq!(lost(&a), lost(&b));
    }

    #[test]
    fn duplication_releases_two_identical_copies() {
        let mut l = faulty(
            10,
            FaultConfig {
                duplicate: 5.0,
                ..Default::default()
            },
            3,
        );
        let d = run(&mut l, N);
        let dups = d.iter().filter(|d| d.duplicated).count() as u64;
        assert_eq!(dups, l.stats().duplicated);
        assert_binomial(dups, N as u64, 5.0);
        let out = drain(&mut l);
        assert_eq!(out.len() as u64, N as u64 + dups);
        assert_eq!(l.stats().released, N as u64 + dups);
        // Each duplicate sits right after its original, same time, same bytes.
        let mut i = 0;
        for (n, dec) in d.iter().enumerate() {
            assert_eq!(out[i].packet.bytes, frame(n as u32));
            assert_eq!(Some(out[i].due), dec.due);
            if dec.duplicated {
                assert_eq!(out[i + 1], out[i]);
                i += 1;
            }
            i += 1;
        }
    }

    #[test]
    fn corruption_flips_exactly_one_bit() {
        let mut l = faulty(
            0,
            FaultConfig {
                corrupt: 10.0,
                ..Default::default()
            },
            5,
        );
        let d = run(&mut l, N);
        let out = drain(&mut l);
        let mut flipped = 0;
        for (n, (dec, r)) in d.iter().zip(&out).enumerate() {
            let orig = frame(n as u32);
            let bits: u32 = orig
                .iter()
                .zip(&r.packet.bytes)
                .map(|(a, b)| (a ^ b).count_ones())
                .sum();
            match dec.corrupted {
                Some(f) => {
                    assert_eq!(bits, 1);
                    assert_eq!(orig[f.byte] ^ r.packet.bytes[f.byte], 1 << f.bit);
                    flipped += 1;
                }
                None => assert_eq!(bits, 0),
            }
        }
        assert_eq!(flipped, l.stats().corrupted);
        assert_binomial(flipped, N as u64, 10.0);
        // Every byte and every bit gets hit at some point.
        let mut bytes = [false; 14];
        let mut bits = [false; 8];
        for f in d.iter().filter_map(|d| d.corrupted) {
            bytes[f.byte] = true;
            bits[f.bit as usize] = true;
        }
        assert!(bytes.iter().all(|&b| b) && bits.iter().all(|&b| b));
    }

    #[test]
    fn a_corrupted_duplicate_counts_twice() {
        let mut l = faulty(
            0,
            FaultConfig {
                corrupt: 100.0,
                duplicate: 100.0,
                ..Default::default()
            },
            5,
        );
        run(&mut l, 10);
        let s = l.stats();
        assert_eq!((s.duplicated, s.corrupted), (10, 20));
        let out = drain(&mut l);
        for (k, pair) in out.chunks(2).enumerate() {
            assert_eq!(pair[0], pair[1]);
            assert_ne!(pair[0].packet.bytes, frame(k as u32));
        }
        assert_eq!(l.stats().released, 20);
    }

    #[test]
    fn outages_drop_exactly_the_frames_in_the_window() {
        let outages = vec![
            Outage {
                start: 2 * SEC,
                end: 3 * SEC,
            },
            Outage {
                start: 5 * SEC,
                end: 5 * SEC + 500 * MS,
            },
        ];
        let mut l = faulty(
            50,
            FaultConfig {
                outages: outages.clone(),
                ..Default::default()
            },
            1,
        );
        let d = run(&mut l, N);
        for (i, dec) in d.iter().enumerate() {
            let t = MS * i as u32;
            let inside = outages.iter().any(|o| o.contains(t));
            assert_eq!(dec.dropped == Some(DropCause::Outage), inside, "at {t:?}");
            assert_eq!(dec.dropped.is_some(), inside);
        }
        // [2 s, 3 s) and [5 s, 5.5 s) at 1 ms spacing: ends excluded.
        assert_eq!(l.stats().dropped_outage, 1000 + 500);
        assert!(d[1999].dropped.is_none() && d[2000].dropped.is_some());
        assert!(d[2999].dropped.is_some() && d[3000].dropped.is_none());
    }

    const SEC: Duration = Duration::from_secs(1);

    fn jittered(reorder: bool) -> (Vec<Decision>, Vec<Released>, FaultStats) {
        let mut l = faulty(
            100,
            FaultConfig {
                jitter: 50 * MS,
                jitter_reorder: reorder,
                ..Default::default()
            },
            11,
        );
        let d = run(&mut l, 2000);
        let out = drain(&mut l);
        (d, out, l.stats())
    }

    fn arrival_no(r: &Released) -> u32 {
        u32::from_le_bytes(r.packet.bytes[10..14].try_into().unwrap())
    }

    #[test]
    fn jitter_keeps_order_when_asked() {
        let (d, out, s) = jittered(false);
        let order: Vec<u32> = out.iter().map(arrival_no).collect();
        assert_eq!(order, (0..2000).collect::<Vec<_>>());
        assert_eq!(
            s.jittered,
            d.iter().filter(|d| d.jitter_ns != 0).count() as u64
        );
        assert!(s.jittered > 1900);
        for (i, dec) in d.iter().enumerate() {
            let at = MS * i as u32;
            let own = (at + 100 * MS).as_nanos() as i64 + dec.jitter_ns;
            let due = dec.due.unwrap().as_nanos() as i64;
            // Never earlier than its own draw; later only to keep order.
            assert!(due >= own);
            assert!(dec.jitter_ns.abs() <= 50_000_000);
        }
    }

    #[test]
    fn jitter_reorders_when_allowed() {
        let (d, out, _) = jittered(true);
        let order: Vec<u32> = out.iter().map(arrival_no).collect();
        let inversions = order.windows(2).filter(|w| w[0] > w[1]).count();
        assert!(inversions > 100, "{inversions} inversions");
        let mut sum = 0i64;
        for (i, dec) in d.iter().enumerate() {
            let at = MS * i as u32;
            // Exactly its own draw: uniform in [50, 150] ms after arrival.
            let own = (at + 100 * MS).as_nanos() as i64 + dec.jitter_ns;
            assert_eq!(dec.due.unwrap().as_nanos() as i64, own);
            sum += dec.jitter_ns;
        }
        // Uniform on [-50, 50] ms: sd 28.9 ms, mean over 2000 within 4 se.
        let mean_ms = sum as f64 / 2000.0 / 1e6;
        assert!(mean_ms.abs() < 4.0 * 28.9 / 2000f64.sqrt(), "{mean_ms}");
    }

    #[test]
    fn jitter_never_releases_before_arrival() {
        let mut l = faulty(
            5,
            FaultConfig {
                jitter: 50 * MS,
                jitter_reorder: true,
                ..Default::default()
            },
            2,
        );
        for (i, dec) in run(&mut l, 1000).iter().enumerate() {
            assert!(dec.due.unwrap() >= MS * i as u32);
        }
    }

    #[test]
    fn reordered_frames_skip_the_delay_and_overtake() {
        let mut l = faulty(
            100,
            FaultConfig {
                reorder: 25.0,
                ..Default::default()
            },
            13,
        );
        let d = run(&mut l, N);
        let picked = d.iter().filter(|d| d.reordered).count() as u64;
        assert_eq!(picked, l.stats().reordered);
        assert_binomial(picked, N as u64, 25.0);
        for (i, dec) in d.iter().enumerate() {
            let at = MS * i as u32;
            let want = if dec.reordered { at } else { at + 100 * MS };
            assert_eq!(dec.due, Some(want));
        }
        let out = drain(&mut l);
        let order: Vec<u32> = out.iter().map(arrival_no).collect();
        // Frame 150 of the run, if picked, leaves before frames 51..150.
        let first_picked = d
            .iter()
            .enumerate()
            .position(|(i, d)| i >= 100 && d.reordered)
            .unwrap() as u32;
        let pos = order.iter().position(|&n| n == first_picked).unwrap();
        assert!(order[pos + 1..].contains(&(first_picked - 1)));
    }

    #[test]
    fn faults_hit_only_inside_the_active_window() {
        let window = Outage {
            start: Duration::from_secs(1),
            end: Duration::from_secs(2),
        };
        let faults = FaultConfig {
            loss: 100.0,
            corrupt: 100.0,
            active: Some(window),
            ..FaultConfig::default()
        };
        let mut f = faulty(10, faults, 3);
        for (i, at_ms) in [500u64, 999, 1000, 1500, 1999, 2000, 2500]
            .into_iter()
            .enumerate()
        {
            let d = f.push(Duration::from_millis(at_ms), frame(i as u32));
            let inside = (1000..2000).contains(&at_ms);
            assert_eq!(d.dropped.is_some(), inside, "frame at {at_ms} ms");
            assert!(d.corrupted.is_none());
        }
        assert_eq!(f.stats().dropped_random, 3);
    }

    #[test]
    fn no_fault_is_exactly_the_plain_delay_line() {
        for baud in [None, Some(57_600)] {
            let cfg = DirectionConfig {
                delay: 30 * MS,
                baud,
            };
            let mut plain = DelayLine::new(cfg);
            let mut f = FaultyLine::new(cfg, FaultConfig::default(), 99).unwrap();
            let mut rng = Xoshiro256::seed_from_u64(4);
            let mut now = Duration::ZERO;
            for i in 0..5000u32 {
                now += Duration::from_micros(below(rng.next_u64(), 3000));
                let len = 10 + below(rng.next_u64(), 270) as usize;
                let p = vec![i as u8; len];
                let due = plain.push(now, p.clone());
                assert_eq!(f.push(now, p).due, Some(due));
                // Poll at odd times so partial releases are compared too.
                if i % 7 == 0 {
                    loop {
                        let a = plain.pop_due(now);
                        assert_eq!(a, f.pop_due(now));
                        if a.is_none() {
                            break;
                        }
                    }
                }
            }
            loop {
                let a = plain.pop_due(Duration::MAX);
                assert_eq!(a, f.pop_due(Duration::MAX));
                if a.is_none() {
                    break;
                }
            }
            let s = f.stats();
            assert_eq!((s.received, s.released), (5000, 5000));
            assert_eq!(
                FaultStats {
                    received: 0,
                    released: 0,
                    ..s
                },
                FaultStats::default()
            );
        }
    }

    #[test]
    fn counters_account_for_every_frame() {
        let mut l = faulty(100, everything(), 21);
        run(&mut l, N);
        let mid = l.stats();
        let pending = l.len() as u64;
        let lost = mid.dropped_random + mid.dropped_burst + mid.dropped_outage;
        assert_eq!(mid.received + mid.duplicated, mid.released + lost + pending);
        drain(&mut l);
        let s = l.stats();
        assert_eq!(s.received + s.duplicated, s.released + lost);
        assert!(s.dropped_random > 0 && s.dropped_burst > 0 && s.dropped_outage == 100);
        assert!(s.duplicated > 0 && s.reordered > 0 && s.corrupted > 0 && s.jittered > 0);
    }

    #[test]
    fn bad_configs_are_refused() {
        let cfg = DirectionConfig::default();
        let bad = |faults| FaultyLine::new(cfg, faults, 1).unwrap_err();
        assert_eq!(
            bad(FaultConfig {
                loss: 100.5,
                ..Default::default()
            }),
            FaultError::Percent {
                field: "loss",
                value: 100.5
            }
        );
        assert!(matches!(
            bad(FaultConfig {
                corrupt: f64::NAN,
                ..Default::default()
            }),
            FaultError::Percent {
                field: "corrupt",
                ..
            }
        ));
        assert!(matches!(
            bad(FaultConfig {
                gilbert_elliott: Some(GilbertElliott {
                    p: 1.0,
                    r: -1.0,
                    loss_bad: 100.0,
                    loss_good: 0.0
                }),
                ..Default::default()
            }),
            FaultError::Percent {
                field: "gilbert_elliott.r",
                ..
            }
        ));
        assert_eq!(
            bad(FaultConfig {
                outages: vec![Outage {
                    start: SEC,
                    end: SEC
                }],
                ..Default::default()
            }),
            FaultError::EmptyOutage {
                start: SEC,
                end: SEC
            }
        );
        assert!(FaultConfig::default().is_none());
        assert!(!everything().is_none());
    }

    #[test]
    fn extreme_percentages_are_never_and_always() {
        let mut l = faulty(
            0,
            FaultConfig {
                loss: 100.0,
                ..Default::default()
            },
            1,
        );
        assert!(run(&mut l, 1000).iter().all(|d| d.dropped.is_some()));
        assert!(!hit(u64::MAX, 0.0) && hit(u64::MAX, 100.0) && hit(0, 1e-9));
    }
}
