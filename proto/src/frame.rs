//! MAVLink framing: a byte-stream splitter that does not trust its input
//! (`FrameParser`), the validated frame it yields (`RawFrame`), and the
//! encoder that turns a `MavMessage` into MAVLink 2 frame bytes.
//!
//! The parser only ever accepts a frame whose checksum matches with the
//! message's CRC_EXTRA from the common dialect. On any doubt it drops a single
//! byte and rescans, so a false start marker inside garbage can never swallow
//! a real frame that follows it.

use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message};

/// MAVLink 1 start marker.
pub const STX_V1: u8 = 0xFE;
/// MAVLink 2 start marker.
pub const STX_V2: u8 = 0xFD;
/// MAVLink 2 incompatibility flag: the frame carries a 13-byte signature.
pub const IFLAG_SIGNED: u8 = 0x01;
/// Length of a MAVLink 2 signature block (link id, 6-byte timestamp, 6-byte value).
pub const SIGNATURE_LEN: usize = 13;
/// Header length (after the start marker) of MAVLink 1 frames.
const V1_HEADER: usize = 5;
/// Header length (after the start marker) of MAVLink 2 frames.
const V2_HEADER: usize = 9;
/// The longest frame: MAVLink 2, 255-byte payload, signed.
pub const MAX_FRAME_LEN: usize = 1 + V2_HEADER + 255 + 2 + SIGNATURE_LEN;

/// The signature block of a signed MAVLink 2 frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Signature {
    /// Link on which the frame was signed.
    pub link_id: u8,
    /// 48-bit timestamp in units of 10 µs since 2015-01-01.
    pub timestamp: u64,
    /// The first 6 bytes of the SHA-256 signature.
    pub value: [u8; 6],
}

/// Why a byte slice is not one valid frame, or why a frame did not decode.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// The first byte is neither 0xFE nor 0xFD.
    #[error("no MAVLink start marker")]
    NoStartMarker,
    /// Fewer bytes than the header announces.
    #[error("frame truncated: need {need} bytes, have {have}")]
    Truncated {
        /// Length the header announces.
        need: usize,
        /// Bytes available.
        have: usize,
    },
    /// More bytes than the header announces.
    #[error("trailing bytes after frame: frame is {need} bytes, slice is {have}")]
    Trailing {
        /// Length the header announces.
        need: usize,
        /// Bytes given.
        have: usize,
    },
    /// MAVLink 2 incompatibility flags other than "signed" are not supported,
    /// and the spec says such frames must be dropped.
    #[error("unsupported MAVLink 2 incompatibility flags {0:#04x}")]
    UnsupportedFlags(u8),
    /// The message id is not in the common dialect, so its CRC cannot be checked.
    #[error("message id {0} is not in the common dialect")]
    UnknownMessage(u32),
    /// The checksum does not match.
    #[error("bad checksum: frame says {found:#06x}, computed {computed:#06x}")]
    BadCrc {
        /// Checksum carried by the frame.
        found: u16,
        /// Checksum computed over the frame.
        computed: u16,
    },
    /// The payload failed to decode into a message (e.g. an out-of-range enum).
    #[error("payload of message {msgid} does not decode: {reason}")]
    Decode {
        /// Message id.
        msgid: u32,
        /// The decoder's complaint.
        reason: String,
    },
}

/// A validated MAVLink frame, keeping its exact bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawFrame {
    bytes: Vec<u8>,
}

/// True when `msgid` belongs to the common dialect.
pub fn is_known_msgid(msgid: u32) -> bool {
    // `extra_crc` answers 0 for unknown ids, but 0 is also a legal CRC_EXTRA,
    // so ask the dialect for a message of that id instead.
    MavMessage::default_message_from_id(msgid).is_some()
}

/// What the header at the start of `buf` says, if there are enough bytes to tell.
enum Probe {
    /// Need more bytes to know the frame length.
    NeedHeader,
    /// The frame is `len` bytes long.
    Len(usize),
}

fn probe(buf: &[u8]) -> Result<Probe, FrameError> {
    match buf.first() {
        None => Ok(Probe::NeedHeader),
        Some(&STX_V1) => match buf.get(1) {
            None => Ok(Probe::NeedHeader),
            Some(&len) => Ok(Probe::Len(1 + V1_HEADER + len as usize + 2)),
        },
        Some(&STX_V2) => {
            if buf.len() < 3 {
                return Ok(Probe::NeedHeader);
            }
            let flags = buf[2];
            if flags & !IFLAG_SIGNED != 0 {
                return Err(FrameError::UnsupportedFlags(flags));
            }
            let sig = if flags & IFLAG_SIGNED != 0 {
                SIGNATURE_LEN
            } else {
                0
            };
            Ok(Probe::Len(1 + V2_HEADER + buf[1] as usize + 2 + sig))
        }
        Some(_) => Err(FrameError::NoStartMarker),
    }
}

impl RawFrame {
    /// Validate `bytes` as exactly one frame.
    pub fn parse(bytes: &[u8]) -> Result<RawFrame, FrameError> {
        let have = bytes.len();
        let need = match probe(bytes)? {
            // Too short to say its length: short of the shortest frame.
            Probe::NeedHeader => 1 + V1_HEADER + 2,
            Probe::Len(n) => n,
        };
        if have < need {
            return Err(FrameError::Truncated { need, have });
        }
        if have > need {
            return Err(FrameError::Trailing { need, have });
        }
        let frame = RawFrame {
            bytes: bytes.to_vec(),
        };
        let msgid = frame.msgid();
        if !is_known_msgid(msgid) {
            return Err(FrameError::UnknownMessage(msgid));
        }
        let header_len = frame.header_len();
        let payload_end = 1 + header_len + frame.payload_len();
        let computed = mavlink::calculate_crc(&bytes[1..payload_end], MavMessage::extra_crc(msgid));
        let found = u16::from_le_bytes([bytes[payload_end], bytes[payload_end + 1]]);
        if computed != found {
            return Err(FrameError::BadCrc { found, computed });
        }
        Ok(frame)
    }

    fn header_len(&self) -> usize {
        match self.version() {
            MavlinkVersion::V1 => V1_HEADER,
            MavlinkVersion::V2 => V2_HEADER,
        }
    }

    fn payload_len(&self) -> usize {
        self.bytes[1] as usize
    }

    /// The exact bytes of the frame, as received.
    pub fn bytes(&self) -> &[u8] {
        &self.bytes
    }

    /// The exact bytes of the frame, as received.
    pub fn into_bytes(self) -> Vec<u8> {
        self.bytes
    }

    /// MAVLink 1 or 2.
    pub fn version(&self) -> MavlinkVersion {
        if self.bytes[0] == STX_V1 {
            MavlinkVersion::V1
        } else {
            MavlinkVersion::V2
        }
    }

    /// The header byte at `v1_index` of a MAVLink 1 frame, which MAVLink 2 has two bytes
    /// later (after its flags).
    fn header_byte(&self, v1_index: usize) -> u8 {
        match self.version() {
            MavlinkVersion::V1 => self.bytes[v1_index],
            MavlinkVersion::V2 => self.bytes[v1_index + 2],
        }
    }

    /// Packet sequence number.
    pub fn seq(&self) -> u8 {
        self.header_byte(2)
    }

    /// Sender system id.
    pub fn sysid(&self) -> u8 {
        self.header_byte(3)
    }

    /// Sender component id.
    pub fn compid(&self) -> u8 {
        self.header_byte(4)
    }

    /// Message id (8 bits in MAVLink 1, 24 bits in MAVLink 2).
    pub fn msgid(&self) -> u32 {
        match self.version() {
            MavlinkVersion::V1 => self.bytes[5] as u32,
            MavlinkVersion::V2 => {
                u32::from_le_bytes([self.bytes[7], self.bytes[8], self.bytes[9], 0])
            }
        }
    }

    /// The header as rust-mavlink represents it.
    pub fn header(&self) -> MavHeader {
        MavHeader {
            system_id: self.sysid() as u32,
            component_id: self.compid(),
            sequence: self.seq(),
        }
    }

    /// True when the MAVLink 2 "signed" flag is set.
    pub fn is_signed(&self) -> bool {
        self.version() == MavlinkVersion::V2 && self.bytes[2] & IFLAG_SIGNED != 0
    }

    /// The payload bytes (MAVLink 2 payloads may have trailing zeros cut).
    pub fn payload(&self) -> &[u8] {
        let start = 1 + self.header_len();
        &self.bytes[start..start + self.payload_len()]
    }

    /// The signature block of a signed frame.
    pub fn signature(&self) -> Option<Signature> {
        if !self.is_signed() {
            return None;
        }
        let s = &self.bytes[self.bytes.len() - SIGNATURE_LEN..];
        let mut ts = [0u8; 8];
        ts[..6].copy_from_slice(&s[1..7]);
        Some(Signature {
            link_id: s[0],
            timestamp: u64::from_le_bytes(ts),
            value: s[7..13].try_into().expect("6 bytes"),
        })
    }

    /// Decode the payload into a common-dialect message. Never panics.
    pub fn decode(&self) -> Result<MavMessage, FrameError> {
        MavMessage::parse(self.version(), self.msgid(), self.payload()).map_err(|e| {
            FrameError::Decode {
                msgid: self.msgid(),
                reason: e.to_string(),
            }
        })
    }

    /// The system a frame is addressed to: the message's `target_system`
    /// field, or 0 (broadcast) for messages without one or that do not decode.
    pub fn target_system(&self) -> u8 {
        self.decode()
            .ok()
            .and_then(|m| m.target_system_id())
            .unwrap_or(0)
    }
}

/// Counters kept by a [`FrameParser`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ParserStats {
    /// Frames that passed every check.
    pub frames_ok: u64,
    /// Of those, MAVLink 1 frames.
    pub mavlink1: u64,
    /// Candidates whose checksum did not match.
    pub bad_crc: u64,
    /// Candidates whose message id is not in the dialect (real frames of
    /// another dialect, or noise that happened to contain a start marker).
    pub unknown_msgid: u64,
    /// Candidates with unsupported MAVLink 2 incompatibility flags.
    pub bad_flags: u64,
    /// Bytes dropped while resynchronising.
    pub bytes_discarded: u64,
}

impl ParserStats {
    /// Add another parser's counters to these.
    pub fn add(&mut self, other: &ParserStats) {
        self.frames_ok += other.frames_ok;
        self.mavlink1 += other.mavlink1;
        self.bad_crc += other.bad_crc;
        self.unknown_msgid += other.unknown_msgid;
        self.bad_flags += other.bad_flags;
        self.bytes_discarded += other.bytes_discarded;
    }
}

/// Splits a byte stream into validated frames.
#[derive(Debug, Default)]
pub struct FrameParser {
    buf: Vec<u8>,
    /// Bytes before `start` are consumed; compacting lazily keeps `push` cheap.
    start: usize,
    stats: ParserStats,
}

impl FrameParser {
    /// An empty parser.
    pub fn new() -> Self {
        Self::default()
    }

    /// Append received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        if self.start > 0 && self.start >= self.buf.len() / 2 {
            self.buf.drain(..self.start);
            self.start = 0;
        }
        self.buf.extend_from_slice(bytes);
    }

    /// The next complete valid frame, if the bytes pushed so far hold one.
    pub fn next_frame(&mut self) -> Option<RawFrame> {
        loop {
            let pending = &self.buf[self.start..];
            // Skip straight to the next start marker.
            let Some(off) = pending.iter().position(|&b| b == STX_V1 || b == STX_V2) else {
                self.discard(pending.len());
                return None;
            };
            self.discard(off);
            let pending = &self.buf[self.start..];
            let need = match probe(pending) {
                Ok(Probe::NeedHeader) => return None,
                Ok(Probe::Len(n)) => n,
                Err(_) => {
                    self.stats.bad_flags += 1;
                    self.discard(1);
                    continue;
                }
            };
            if pending.len() < need {
                return None;
            }
            match RawFrame::parse(&pending[..need]) {
                Ok(frame) => {
                    self.start += need;
                    self.stats.frames_ok += 1;
                    if frame.version() == MavlinkVersion::V1 {
                        self.stats.mavlink1 += 1;
                    }
                    return Some(frame);
                }
                Err(e) => {
                    match e {
                        FrameError::BadCrc { .. } => self.stats.bad_crc += 1,
                        FrameError::UnknownMessage(_) => self.stats.unknown_msgid += 1,
                        _ => self.stats.bad_flags += 1,
                    }
                    self.discard(1);
                }
            }
        }
    }

    /// End of input: return every frame still buffered, abandoning any
    /// candidate that can no longer complete. A false start marker whose
    /// length field points past the end would otherwise hide the real frames
    /// behind it. Datagram transports call this after each datagram, because
    /// a frame never spans two datagrams.
    pub fn finish(&mut self) -> Vec<RawFrame> {
        let mut out = Vec::new();
        loop {
            out.extend(self.by_ref());
            if self.pending_len() == 0 {
                return out;
            }
            self.discard(1);
        }
    }

    /// Bytes buffered but not yet consumed.
    pub fn pending_len(&self) -> usize {
        self.buf.len() - self.start
    }

    /// Counters so far.
    pub fn stats(&self) -> ParserStats {
        self.stats
    }

    /// Bytes the parser has allocated for its buffer (at least
    /// [`pending_len`](Self::pending_len)).
    pub fn buffered_bytes(&self) -> usize {
        self.buf.capacity()
    }

    fn discard(&mut self, n: usize) {
        self.start += n;
        self.stats.bytes_discarded += n as u64;
        if self.start == self.buf.len() {
            self.buf.clear();
            self.start = 0;
        }
    }
}

impl Iterator for FrameParser {
    type Item = RawFrame;
    fn next(&mut self) -> Option<RawFrame> {
        self.next_frame()
    }
}

/// Serialize `msg` as one unsigned MAVLink 2 frame.
pub fn encode_v2(msg: &MavMessage, sysid: u8, compid: u8, seq: u8) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message(
        MavHeader {
            system_id: sysid as u32,
            component_id: compid,
            sequence: seq,
        },
        msg,
    );
    raw.raw_bytes().to_vec()
}

/// [`encode_v2`] with `patch` applied to the payload bytes, the CRC computed over the patched
/// frame. The patch must not change the payload's length.
pub fn encode_v2_patched(
    msg: &MavMessage,
    sysid: u8,
    compid: u8,
    seq: u8,
    patch: impl FnOnce(&mut [u8]),
) -> Vec<u8> {
    let mut bytes = encode_v2(msg, sysid, compid, seq);
    let end = bytes.len() - 2;
    patch(&mut bytes[1 + V2_HEADER..end]);
    recompute_crc_v2(&mut bytes);
    bytes
}

/// Writes the checksum of `frame`, an unsigned MAVLink 2 frame of a common-dialect message,
/// over its header and payload as they are now.
pub(crate) fn recompute_crc_v2(frame: &mut [u8]) {
    let end = frame.len() - 2;
    let msgid = u32::from_le_bytes([frame[7], frame[8], frame[9], 0]);
    let crc = mavlink::calculate_crc(&frame[1..end], MavMessage::extra_crc(msgid));
    frame[end..].copy_from_slice(&crc.to_le_bytes());
}

/// Encodes messages from one (system, component), numbering them in sequence.
#[derive(Debug, Clone)]
pub struct FrameEncoder {
    /// Sender system id.
    pub sysid: u8,
    /// Sender component id.
    pub compid: u8,
    seq: u8,
}

impl FrameEncoder {
    /// An encoder whose first frame has sequence number 0.
    pub fn new(sysid: u8, compid: u8) -> Self {
        FrameEncoder {
            sysid,
            compid,
            seq: 0,
        }
    }

    /// Serialize `msg` as the next MAVLink 2 frame.
    pub fn encode(&mut self, msg: &MavMessage) -> Vec<u8> {
        let seq = self.next_seq();
        encode_v2(msg, self.sysid, self.compid, seq)
    }

    /// Takes the sequence number of the next frame, for a layer above that builds the
    /// frame bytes itself (a signed frame is encoded and signed in one go).
    pub fn next_seq(&mut self) -> u8 {
        let seq = self.seq;
        self.seq = self.seq.wrapping_add(1);
        seq
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::heartbeat;
    use mavlink::dialects::common::{MavType, TIMESYNC_DATA};
    use proptest::prelude::*;

    /// X.25 CRC written out from the MAVLink spec, independent of rust-mavlink.
    fn x25(data: &[u8], extra: u8) -> u16 {
        let mut crc: u16 = 0xFFFF;
        for &b in data.iter().chain(std::iter::once(&extra)) {
            let mut tmp = b ^ (crc & 0xFF) as u8;
            tmp ^= tmp << 4;
            crc = (crc >> 8) ^ ((tmp as u16) << 8) ^ ((tmp as u16) << 3) ^ ((tmp as u16) >> 4);
        }
        crc
    }

    /// HEARTBEAT from sysid 255 / compid 190, seq 7, built by hand from the
    /// spec: payload is custom_mode u32, type, autopilot, base_mode,
    /// system_status, mavlink_version; CRC_EXTRA of HEARTBEAT is 50.
    fn hand_heartbeat_v2() -> Vec<u8> {
        let payload = [0, 0, 0, 0, 6, 8, 0, 4, 3];
        let mut f = vec![0xFD, payload.len() as u8, 0, 0, 7, 255, 190, 0, 0, 0];
        f.extend_from_slice(&payload);
        let crc = x25(&f[1..], 50);
        f.extend_from_slice(&crc.to_le_bytes());
        f
    }

    #[test]
    fn golden_heartbeat_v2_matches_encoder_and_parser() {
        let golden = hand_heartbeat_v2();
        assert_eq!(golden.len(), 21);
        // Pin the checksum so a change in either CRC implementation shows up.
        assert_eq!(&golden[19..], &x25(&golden[1..19], 50).to_le_bytes());
        assert_eq!(encode_v2(&heartbeat(), 255, 190, 7), golden);

        let f = RawFrame::parse(&golden).unwrap();
        assert_eq!(f.version(), MavlinkVersion::V2);
        assert_eq!(
            (f.seq(), f.sysid(), f.compid(), f.msgid()),
            (7, 255, 190, 0)
        );
        assert!(!f.is_signed());
        assert_eq!(f.signature(), None);
        assert_eq!(f.payload(), &[0, 0, 0, 0, 6, 8, 0, 4, 3]);
        assert_eq!(f.decode().unwrap(), heartbeat());
        assert_eq!(f.bytes(), &golden[..]);
    }

    #[test]
    fn golden_heartbeat_v1() {
        let payload = [1, 0, 0, 0, 10, 8, 0, 4, 3];
        let mut f = vec![0xFE, 9, 3, 1, 1, 0];
        f.extend_from_slice(&payload);
        let crc = x25(&f[1..], 50);
        f.extend_from_slice(&crc.to_le_bytes());
        let mut p = FrameParser::new();
        p.push(&f);
        let frame = p.next_frame().unwrap();
        assert_eq!(frame.version(), MavlinkVersion::V1);
        assert_eq!((frame.seq(), frame.sysid(), frame.msgid()), (3, 1, 0));
        let MavMessage::HEARTBEAT(hb) = frame.decode().unwrap() else {
            panic!("not a heartbeat");
        };
        assert_eq!(hb.custom_mode, 1);
        assert_eq!(hb.mavtype, MavType::MAV_TYPE_GROUND_ROVER);
        assert_eq!(p.stats().mavlink1, 1);
    }

    #[test]
    fn golden_timesync_v2_trailing_zeros_trimmed() {
        // tc1 = 0, ts1 = 0x0102: MAVLink 2 cuts the payload after the last
        // non-zero byte, so only 10 of 16 payload bytes are on the wire.
        let msg = MavMessage::TIMESYNC(TIMESYNC_DATA {
            tc1: 0,
            ts1: 0x0102,
            ..Default::default()
        });
        let bytes = encode_v2(&msg, 1, 1, 0);
        let mut expect = vec![0xFD, 10, 0, 0, 0, 1, 1, 111, 0, 0];
        expect.extend_from_slice(&[0, 0, 0, 0, 0, 0, 0, 0, 0x02, 0x01]);
        let crc = x25(&expect[1..], 34);
        expect.extend_from_slice(&crc.to_le_bytes());
        assert_eq!(bytes, expect);
        assert_eq!(RawFrame::parse(&bytes).unwrap().decode().unwrap(), msg);
    }

    #[test]
    fn signed_frame_exposes_signature() {
        let mut f = hand_heartbeat_v2();
        f[2] = IFLAG_SIGNED;
        // The CRC covers the flags byte, so recompute it.
        let n = f.len();
        let crc = x25(&f[1..n - 2], 50);
        f[n - 2..].copy_from_slice(&crc.to_le_bytes());
        f.push(9); // link id
        f.extend_from_slice(&[1, 2, 3, 4, 5, 6]); // timestamp, little endian
        f.extend_from_slice(&[0xA, 0xB, 0xC, 0xD, 0xE, 0xF]);
        let mut p = FrameParser::new();
        p.push(&f);
        let frame = p.next_frame().unwrap();
        assert!(frame.is_signed());
        assert_eq!(frame.bytes().len(), 21 + 13);
        assert_eq!(
            frame.signature(),
            Some(Signature {
                link_id: 9,
                timestamp: 0x0605_0403_0201,
                value: [0xA, 0xB, 0xC, 0xD, 0xE, 0xF],
            })
        );
        assert_eq!(frame.decode().unwrap(), heartbeat());
    }

    fn stream() -> (Vec<u8>, Vec<Vec<u8>>) {
        let mut enc = FrameEncoder::new(3, 1);
        let frames: Vec<Vec<u8>> = (0..5)
            .map(|i| {
                enc.encode(&MavMessage::TIMESYNC(TIMESYNC_DATA {
                    tc1: i,
                    ts1: 0x0A0D_1113,
                    ..Default::default()
                }))
            })
            .collect();
        let mut s = vec![0x00, 0xFD, 0x33, 0x44];
        for f in &frames {
            s.extend_from_slice(f);
            s.extend_from_slice(&[0x0A, 0x0D, 0xFD, 0x05]);
        }
        (s, frames)
    }

    #[test]
    fn split_at_every_byte_and_all_at_once() {
        let (s, frames) = stream();
        for split in 0..=s.len() {
            let mut p = FrameParser::new();
            let mut got = Vec::new();
            p.push(&s[..split]);
            got.extend(p.by_ref().map(RawFrame::into_bytes));
            p.push(&s[split..]);
            got.extend(p.by_ref().map(RawFrame::into_bytes));
            assert_eq!(got, frames, "split at {split}");
        }
    }

    #[test]
    fn byte_by_byte_starved_reads() {
        let (s, frames) = stream();
        let mut p = FrameParser::new();
        let mut got = Vec::new();
        for b in &s {
            p.push(std::slice::from_ref(b));
            while let Some(f) = p.next_frame() {
                got.push(f.into_bytes());
            }
            // Nothing may come out of an empty read either.
            p.push(&[]);
            assert!(p.next_frame().is_none());
        }
        assert_eq!(got, frames);
        assert_eq!(p.stats().frames_ok, 5);
        // The trailing "0xFD 0x05" waits for more bytes; everything else that
        // is not a frame was discarded.
        let total: usize = frames.iter().map(Vec::len).sum();
        assert_eq!(
            p.stats().bytes_discarded as usize + total + p.pending_len(),
            s.len()
        );
    }

    #[test]
    fn bad_crc_is_counted_and_skipped() {
        let good = hand_heartbeat_v2();
        let mut bad = good.clone();
        bad[12] ^= 0xFF;
        let mut p = FrameParser::new();
        p.push(&bad);
        p.push(&good);
        assert_eq!(p.next_frame().unwrap().bytes(), &good[..]);
        assert!(p.next_frame().is_none());
        assert_eq!(p.stats().bad_crc, 1);
        assert_eq!(p.stats().bytes_discarded, bad.len() as u64);
    }

    #[test]
    fn unknown_msgid_is_counted() {
        let mut f = vec![0xFD, 1, 0, 0, 0, 1, 1, 0xFF, 0xFF, 0xFF, 0];
        let crc = x25(&f[1..], 0);
        f.extend_from_slice(&crc.to_le_bytes());
        let mut p = FrameParser::new();
        p.push(&f);
        assert!(p.next_frame().is_none());
        assert_eq!(p.stats().unknown_msgid, 1);
    }

    proptest! {
        #[test]
        fn arbitrary_bytes_never_panic(chunks in proptest::collection::vec(
            proptest::collection::vec(any::<u8>(), 0..300), 0..8)) {
            let mut p = FrameParser::new();
            for c in &chunks {
                p.push(c);
                while let Some(f) = p.next_frame() {
                    let _ = f.decode();
                    let _ = f.signature();
                    let _ = f.target_system();
                }
            }
            prop_assert!(p.pending_len() <= MAX_FRAME_LEN);
        }

        #[test]
        fn valid_frames_survive_surrounding_noise(
            pre in proptest::collection::vec(any::<u8>(), 0..64),
            tc1 in any::<i64>(), ts1 in any::<i64>()) {
            let frame = encode_v2(&MavMessage::TIMESYNC(TIMESYNC_DATA { tc1, ts1, ..Default::default() }), 1, 1, 0);
            let mut p = FrameParser::new();
            p.push(&pre);
            p.push(&frame);
            // Noise can hide a frame only by forming a valid frame that
            // overlaps it, which is as unlikely as a CRC collision.
            let got = p.finish();
            prop_assert!(got.iter().any(|f| f.bytes() == &frame[..]));
        }

        #[test]
        fn any_payload_decodes_without_panic(msgid in 0u32..70000,
            payload in proptest::collection::vec(any::<u8>(), 0..256)) {
            let _ = MavMessage::parse(MavlinkVersion::V2, msgid, &payload);
            let _ = MavMessage::parse(MavlinkVersion::V1, msgid, &payload);
        }
    }
}
