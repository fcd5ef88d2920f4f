//! MAVLink 2 message signing (mavlink.io/en/guide/message_signing.html),
//! shared by the ground station and the vehicles: the secret key
//! ([`SigningKey`]), the sending side ([`Signer`]) and the receiving side
//! ([`Verifier`]).
//!
//! A signed frame is an ordinary MAVLink 2 frame with incompatibility flag
//! 0x01 set (and the CRC computed with that flag, since the CRC covers every
//! header byte after the start marker), followed by 13 bytes: link id,
//! 48-bit little-endian timestamp in 10 µs units since 2015-01-01 00:00:00
//! UTC, and the first 6 bytes of
//! SHA-256(key ‖ every frame byte from the start marker to the timestamp).
//!
//! Pure core: nothing here reads a clock; callers pass UNIX time in
//! microseconds. Only [`SigningKey::load`] touches the file system.
//!
//! It builds on [`crate::frame`], which parses the signature block but knows
//! nothing of keys; the dependency goes one way, signing to frame.

use std::collections::{BTreeSet, HashMap};
use std::fmt;
use std::io;
use std::path::{Path, PathBuf};

use mavlink::dialects::common::MavMessage;
use mavlink::MavlinkVersion;
use sha2::{Digest, Sha256};

use crate::frame::{
    encode_v2, recompute_crc_v2, FrameError, RawFrame, IFLAG_SIGNED, SIGNATURE_LEN, STX_V2,
};

/// 2015-01-01 00:00:00 UTC as UNIX seconds: the origin of signing timestamps.
pub const SIGNING_EPOCH_UNIX_SECS: u64 = 1_420_070_400;
/// The largest timestamp 48 bits hold (reached in 2104).
pub const MAX_TIMESTAMP: u64 = (1 << 48) - 1;
/// How far (in 10 µs units) the first timestamp of a new stream may lag the
/// receiver's clock: one minute, as the spec says.
pub const NEW_STREAM_WINDOW: u64 = 60 * 100_000;
/// Length of the signature value at the end of a signed frame.
pub const SIGNATURE_VALUE_LEN: usize = 6;

/// UNIX time in microseconds as a signing timestamp (10 µs units since
/// 2015-01-01). Times before 2015 give 0; times past 2104 saturate.
pub fn timestamp_from_unix_micros(now_unix_micros: u64) -> u64 {
    let since = now_unix_micros.saturating_sub(SIGNING_EPOCH_UNIX_SECS * 1_000_000);
    (since / 10).min(MAX_TIMESTAMP)
}

/// Why a signing key could not be made or loaded. Messages never contain key
/// material: a bad hex digit is reported by position, not by value.
#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    /// A hex key is not exactly 64 characters long.
    #[error("hex signing key must be 64 hex digits, got {0} characters")]
    HexLength(usize),
    /// A hex key has a character that is not a hex digit.
    #[error("hex signing key has a non-hex character at position {0}")]
    HexDigit(usize),
    /// The key file could not be read.
    /// (The OS error is the source, printed after this by `{:#}`, not a second time here.)
    #[error("cannot read signing key file {}", path.display())]
    Read {
        /// The key file.
        path: PathBuf,
        /// The operating system's reason.
        source: io::Error,
    },
    /// The key file is not UTF-8 text.
    #[error("signing key file {} is not UTF-8 text", path.display())]
    NotText {
        /// The key file.
        path: PathBuf,
    },
    /// The key file is empty or only whitespace. Refused because it would
    /// otherwise silently become the SHA-256 of the empty passphrase, a key
    /// anyone can guess.
    #[error("signing key file {} is empty", path.display())]
    Empty {
        /// The key file.
        path: PathBuf,
    },
}

/// A 32-byte MAVLink 2 signing secret. `Debug` and `Display` never show it.
#[derive(Clone, PartialEq, Eq)]
pub struct SigningKey([u8; 32]);

impl SigningKey {
    /// A key from its raw bytes.
    pub fn from_bytes(bytes: [u8; 32]) -> Self {
        SigningKey(bytes)
    }

    /// The raw key bytes, for handing to another MAVLink implementation.
    pub fn as_bytes(&self) -> &[u8; 32] {
        &self.0
    }

    /// A key written as 64 hex digits (either case).
    pub fn from_hex(hex: &str) -> Result<Self, KeyError> {
        let b = hex.as_bytes();
        if b.len() != 64 {
            return Err(KeyError::HexLength(hex.chars().count()));
        }
        let mut key = [0u8; 32];
        let digit = |i: usize| {
            let d = char::from(b[i]).to_digit(16).ok_or(KeyError::HexDigit(i))?;
            Ok(d as u8)
        };
        for (i, k) in key.iter_mut().enumerate() {
            *k = digit(2 * i)? << 4 | digit(2 * i + 1)?;
        }
        Ok(SigningKey(key))
    }

    /// SHA-256 of the passphrase's bytes, as MAVProxy's
    /// `signing setup PASSPHRASE` derives its key, so both share one secret.
    pub fn from_passphrase(passphrase: &str) -> Self {
        SigningKey(sha256(&[passphrase.as_bytes()]))
    }

    /// Read a key file: if its trimmed content is exactly 64 hex digits it is
    /// the key in hex, otherwise the trimmed content is a passphrase (see
    /// [`SigningKey::from_passphrase`]). Trimming lets editors add a newline.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, KeyError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| KeyError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let text = std::str::from_utf8(&bytes).map_err(|_| KeyError::NotText {
            path: path.to_path_buf(),
        })?;
        Self::from_key_text(text).ok_or_else(|| KeyError::Empty {
            path: path.to_path_buf(),
        })
    }

    /// The key a key file with content `text` holds; `None` when it is blank.
    pub fn from_key_text(text: &str) -> Option<Self> {
        let t = text.trim();
        if t.is_empty() {
            return None;
        }
        // A passphrase that happens to be 64 hex digits reads as a hex key;
        // that is the documented format, and what an operator pasting a hex
        // key expects.
        Some(Self::from_hex(t).unwrap_or_else(|_| Self::from_passphrase(t)))
    }

    /// A short public identifier (8 hex digits of SHA-256 of the key), so
    /// logs can show whether two sides hold the same key without showing it.
    pub fn fingerprint(&self) -> String {
        sha256(&[b"formation-key-id", &self.0])[..4]
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect()
    }
}

impl fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("SigningKey(<redacted>)")
    }
}

impl fmt::Display for SigningKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("SigningKey(<redacted>)")
    }
}

fn sha256(parts: &[&[u8]]) -> [u8; 32] {
    let h = parts.iter().fold(Sha256::new(), |h, p| h.chain_update(p));
    h.finalize().into()
}

/// The signature value of a signed frame: the first 6 bytes of
/// SHA-256(key ‖ `signed_part`), where `signed_part` is the frame from the
/// start marker up to and including the timestamp (all but the last 6 bytes).
pub fn signature_of(key: &SigningKey, signed_part: &[u8]) -> [u8; SIGNATURE_VALUE_LEN] {
    let digest = sha256(&[&key.0, signed_part]);
    digest[..SIGNATURE_VALUE_LEN]
        .try_into()
        .expect("a digest is longer")
}

/// Why [`Signer::sign`] refused its input.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SignError {
    /// The bytes are not exactly one valid frame.
    #[error("not a valid frame")]
    Frame(#[from] FrameError),
    /// MAVLink 1 frames have no room for a signature.
    #[error("MAVLink 1 frames cannot be signed")]
    Mavlink1,
    /// The frame already carries a signature; re-signing someone else's
    /// frame would claim it as ours.
    #[error("frame is already signed")]
    AlreadySigned,
}

/// Signs outgoing frames on one link with strictly increasing timestamps.
#[derive(Debug, Clone)]
pub struct Signer {
    key: SigningKey,
    link_id: u8,
    last_timestamp: u64,
}

impl Signer {
    /// A signer for frames sent on link `link_id`.
    pub fn new(key: SigningKey, link_id: u8) -> Self {
        Signer {
            key,
            link_id,
            last_timestamp: 0,
        }
    }

    /// The link id written into every signature.
    pub fn link_id(&self) -> u8 {
        self.link_id
    }

    /// The timestamp of the last signed frame (0 before the first).
    pub fn last_timestamp(&self) -> u64 {
        self.last_timestamp
    }

    /// The timestamp for the next frame: the clock, or one more than the last
    /// one when the clock has not moved (or went back), because receivers
    /// drop any frame whose timestamp is not newer than the last they took.
    pub fn next_timestamp(&mut self, now_unix_micros: u64) -> u64 {
        let ts = timestamp_from_unix_micros(now_unix_micros)
            .max(self.last_timestamp.saturating_add(1))
            .min(MAX_TIMESTAMP);
        self.last_timestamp = ts;
        ts
    }

    /// Sign one unsigned MAVLink 2 frame: set the signed flag, recompute the
    /// CRC (it covers the flags byte), append link id, timestamp and
    /// signature. Header and payload are kept as they are.
    pub fn sign(
        &mut self,
        unsigned_v2_frame: &[u8],
        now_unix_micros: u64,
    ) -> Result<Vec<u8>, SignError> {
        let frame = RawFrame::parse(unsigned_v2_frame)?;
        if frame.version() == MavlinkVersion::V1 {
            return Err(SignError::Mavlink1);
        }
        if frame.is_signed() {
            return Err(SignError::AlreadySigned);
        }
        Ok(self.sign_valid(frame.into_bytes(), now_unix_micros))
    }

    /// Serialize `msg` as one signed MAVLink 2 frame.
    pub fn encode_signed(
        &mut self,
        msg: &MavMessage,
        sysid: u8,
        compid: u8,
        seq: u8,
        now_unix_micros: u64,
    ) -> Vec<u8> {
        self.sign_valid(encode_v2(msg, sysid, compid, seq), now_unix_micros)
    }

    /// `bytes` must be one unsigned MAVLink 2 frame of a common-dialect
    /// message with a correct CRC.
    fn sign_valid(&mut self, mut bytes: Vec<u8>, now_unix_micros: u64) -> Vec<u8> {
        debug_assert!(bytes[0] == STX_V2 && bytes[2] & IFLAG_SIGNED == 0);
        bytes[2] |= IFLAG_SIGNED;
        recompute_crc_v2(&mut bytes);
        let ts = self.next_timestamp(now_unix_micros);
        bytes.reserve(SIGNATURE_LEN);
        bytes.push(self.link_id);
        bytes.extend_from_slice(&ts.to_le_bytes()[..6]);
        let sig = signature_of(&self.key, &bytes);
        bytes.extend_from_slice(&sig);
        bytes
    }
}

/// Frames the next outgoing message, signed when a [`Signer`] is set: one sequence counter per
/// sender, and one signing stream per link id ([`Framer::frame`] on the signer's own link,
/// [`Framer::frame_on`] on any other).
#[derive(Debug)]
pub struct Framer {
    encoder: crate::frame::FrameEncoder,
    signer: Option<Signer>,
    /// Streams on other link ids, created on first use with the signer's key.
    links: std::collections::BTreeMap<u8, Signer>,
}

impl Framer {
    /// A framer for `sysid`/`compid`, signing with `signer` if given.
    pub fn new(sysid: u8, compid: u8, signer: Option<Signer>) -> Self {
        Self {
            encoder: crate::frame::FrameEncoder::new(sysid, compid),
            signer,
            links: std::collections::BTreeMap::new(),
        }
    }

    /// Like [`Framer::frame`], but signed on link `link_id`: each link id is a stream of its
    /// own, with its own timestamps, so receivers keep replay state per link.
    pub fn frame_on(&mut self, msg: &MavMessage, link_id: u8, now_unix_micros: u64) -> Vec<u8> {
        let Some(base) = &self.signer else {
            return self.encoder.encode(msg);
        };
        let signer = if base.link_id == link_id {
            self.signer.as_mut().expect("checked above")
        } else {
            let key = base.key.clone();
            self.links
                .entry(link_id)
                .or_insert_with(|| Signer::new(key, link_id))
        };
        let (sysid, compid) = (self.encoder.sysid, self.encoder.compid);
        let seq = self.encoder.next_seq();
        signer.encode_signed(msg, sysid, compid, seq, now_unix_micros)
    }

    /// The next frame carrying `msg`, stamped (when signing) with `now_unix_micros`.
    pub fn frame(&mut self, msg: &MavMessage, now_unix_micros: u64) -> Vec<u8> {
        let link_id = self.signer.as_ref().map_or(0, Signer::link_id);
        self.frame_on(msg, link_id, now_unix_micros)
    }

    /// Like [`Framer::frame`], with `patch` rewriting the payload bytes before the CRC and the
    /// signature are computed: for a value the typed dialect cannot hold, such as the id of a
    /// command it does not know in the COMMAND_ACK that refuses it. The patch must not change
    /// the payload's length.
    pub fn frame_patched(
        &mut self,
        msg: &MavMessage,
        patch: impl FnOnce(&mut [u8]),
        now_unix_micros: u64,
    ) -> Vec<u8> {
        let (sysid, compid) = (self.encoder.sysid, self.encoder.compid);
        let seq = self.encoder.next_seq();
        let bytes = crate::frame::encode_v2_patched(msg, sysid, compid, seq, patch);
        match &mut self.signer {
            Some(s) => s.sign_valid(bytes, now_unix_micros),
            None => bytes,
        }
    }

    /// True when frames are signed.
    pub fn signs(&self) -> bool {
        self.signer.is_some()
    }
}

/// Why [`Verifier::check`] rejected a frame. Callers count these per reason.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, thiserror::Error)]
pub enum Reject {
    /// A MAVLink 2 frame without a signature, while unsigned frames are not
    /// accepted.
    #[error("unsigned MAVLink 2 frame")]
    Unsigned,
    /// A MAVLink 1 frame (which cannot carry a signature), while unsigned
    /// frames are not accepted.
    #[error("MAVLink 1 frame (cannot be signed)")]
    Mavlink1,
    /// The signature does not match: another key, or a frame altered after
    /// signing.
    #[error("bad signature")]
    BadSignature,
    /// A correctly signed frame whose timestamp is not newer than the last
    /// one accepted from the same (system, component, link): a replay, or a
    /// frame reordered on the way.
    #[error("replayed or reordered signed frame")]
    Replay,
    /// A correctly signed first frame of a stream whose timestamp lags the
    /// receiver's clock by more than a minute: likely a recorded frame.
    #[error("signed frame of a new stream is more than a minute old")]
    TooOld,
}

/// Frames rejected, per [`Reject`] reason. Every receiver that checks signatures counts with
/// this, so the reasons are spelt once.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Rejections {
    /// Rejected as [`Reject::Unsigned`].
    pub unsigned: u64,
    /// Rejected as [`Reject::Mavlink1`].
    pub mavlink1: u64,
    /// Rejected as [`Reject::BadSignature`].
    pub bad_signature: u64,
    /// Rejected as [`Reject::Replay`].
    pub replay: u64,
    /// Rejected as [`Reject::TooOld`].
    pub too_old: u64,
}

impl Rejections {
    fn slot(&mut self, reason: Reject) -> &mut u64 {
        match reason {
            Reject::Unsigned => &mut self.unsigned,
            Reject::Mavlink1 => &mut self.mavlink1,
            Reject::BadSignature => &mut self.bad_signature,
            Reject::Replay => &mut self.replay,
            Reject::TooOld => &mut self.too_old,
        }
    }

    /// Counts one rejection.
    pub fn record(&mut self, reason: Reject) {
        *self.slot(reason) += 1;
    }

    /// How many frames were rejected for `reason`.
    pub fn count(&self, reason: Reject) -> u64 {
        *self.clone().slot(reason)
    }

    /// Frames rejected for any reason.
    pub fn total(&self) -> u64 {
        self.unsigned + self.mavlink1 + self.bad_signature + self.replay + self.too_old
    }
}

/// Counters kept by a [`Verifier`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct VerifierStats {
    /// Signed frames accepted.
    pub signed_ok: u64,
    /// Unsigned frames (MAVLink 1 or 2) let through by `accept_unsigned`.
    pub unsigned_accepted: u64,
    /// Frames rejected, by reason.
    pub rejected: Rejections,
}

impl VerifierStats {
    /// How many frames were rejected for `reason`.
    pub fn count(&self, reason: Reject) -> u64 {
        self.rejected.count(reason)
    }

    /// Frames rejected for any reason.
    pub fn rejected(&self) -> u64 {
        self.rejected.total()
    }
}

/// One signed stream: sender system, sender component, link id.
type StreamKey = (u8, u8, u8);

/// Timestamps older than a stream's newest that a [`Verifier`] with a replay
/// window remembers at most, per stream; beyond, the oldest are forgotten and
/// everything at or below them refused.
pub const MAX_WINDOW_TIMESTAMPS: usize = 1024;

/// What a [`Verifier`] remembers of one stream.
#[derive(Debug, Clone)]
struct StreamState {
    /// The newest timestamp accepted.
    newest: u64,
    /// Older timestamps accepted within the replay window.
    seen: BTreeSet<u64>,
    /// Nothing at or below this is taken (raised when `seen` overflows).
    floor: u64,
}

impl StreamState {
    fn new(ts: u64) -> Self {
        Self {
            newest: ts,
            seen: BTreeSet::new(),
            floor: 0,
        }
    }

    /// Whether `ts` was never accepted and is newer than the newest, or within
    /// `window` behind it.
    fn fresh(&self, ts: u64, window: u64) -> bool {
        ts > self.newest
            || (ts < self.newest
                && ts.saturating_add(window) > self.newest
                && ts > self.floor
                && !self.seen.contains(&ts))
    }

    fn record(&mut self, ts: u64, window: u64) {
        if ts > self.newest {
            if window > 0 {
                self.seen.insert(self.newest);
            }
            self.newest = ts;
            let oldest = self.newest.saturating_sub(window);
            self.seen = self.seen.split_off(&oldest);
        } else if ts < self.newest && window > 0 {
            self.seen.insert(ts);
        }
        while self.seen.len() > MAX_WINDOW_TIMESTAMPS {
            if let Some(first) = self.seen.pop_first() {
                self.floor = self.floor.max(first);
            }
        }
    }
}

/// Checks incoming frames against one key and remembers, per stream, the
/// newest timestamp accepted so replays are refused.
///
/// The replay state is the receiver's to protect: [`Verifier::verify`] only
/// checks, and the timestamp is recorded by [`Verifier::commit`] once the
/// caller has found the frame good for itself too (from the right sender,
/// addressed to it). A genuine frame meant for someone else, replayed at this
/// receiver, therefore cannot move its streams forward and lock out the
/// genuine frames still on their way.
#[derive(Debug, Clone)]
pub struct Verifier {
    key: SigningKey,
    /// Let unsigned MAVLink 1 and 2 frames through (counted). Signed frames
    /// are verified either way.
    pub accept_unsigned: bool,
    /// Only frames with a valid signature add entries, so someone without the
    /// key cannot grow this map.
    replay: HashMap<StreamKey, StreamState>,
    /// How far behind its stream's newest an unseen timestamp may be and still
    /// be taken (signature timestamp units; 0: never, as the MAVLink spec).
    replay_window: u64,
    /// Signed frames stamped before this (signature timestamp units) are too
    /// old, whatever their stream: see [`Verifier::refuse_before`].
    not_before: u64,
    stats: VerifierStats,
}

/// A frame [`Verifier::verify`] found authentic and new, not yet recorded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[must_use = "an authentic frame's timestamp counts only once committed"]
pub struct Authentic {
    /// Its stream and timestamp; `None` for an unsigned frame let through.
    signed: Option<(StreamKey, u64)>,
}

impl Verifier {
    /// A verifier for `key`.
    pub fn new(key: SigningKey, accept_unsigned: bool) -> Self {
        Verifier {
            key,
            accept_unsigned,
            replay: HashMap::new(),
            replay_window: 0,
            not_before: 0,
            stats: VerifierStats::default(),
        }
    }

    /// Takes a signed frame older than its stream's newest if it is at most
    /// `window` behind it and was never taken before: a sliding anti-replay
    /// window (as IPsec's, RFC 4303 section 3.4.3) instead of the MAVLink
    /// spec's "newer than the newest". A link that delays and reorders, or an
    /// attacker who hands over a genuine frame ahead of the delayed ones, then
    /// costs none of the frames still on their way; each frame is still taken
    /// at most once.
    pub fn with_replay_window(mut self, window: std::time::Duration) -> Self {
        self.replay_window = (window.as_micros() / 10).min(u128::from(u64::MAX)) as u64;
        self
    }

    /// Refuses, as [`Reject::TooOld`], every signed frame stamped before
    /// `unix_micros`. A receiver that starts with no replay state sets this to
    /// its own start (less the clock skew it tolerates), so frames recorded
    /// before it started cannot be replayed to it, although the MAVLink
    /// signing spec lets a new stream start up to a minute in the past.
    pub fn refuse_before(&mut self, unix_micros: u64) {
        self.not_before = timestamp_from_unix_micros(unix_micros);
    }

    /// Accept or reject `frame` received at `now_unix_micros`, counting the
    /// outcome. An accepted signed frame becomes its stream's newest.
    pub fn check(&mut self, frame: &RawFrame, now_unix_micros: u64) -> Result<(), Reject> {
        let a = self.verify(frame, now_unix_micros)?;
        self.commit(a);
        Ok(())
    }

    /// Checks `frame` received at `now_unix_micros` without recording it:
    /// rejections are counted, an authentic frame comes back for
    /// [`Verifier::commit`] (or to be dropped by the caller, leaving the
    /// replay state as it was).
    pub fn verify(&mut self, frame: &RawFrame, now_unix_micros: u64) -> Result<Authentic, Reject> {
        let r = self.verify_inner(frame, now_unix_micros);
        if let Err(reason) = r {
            self.stats.rejected.record(reason);
        }
        r
    }

    /// Records an authentic frame: a signed one becomes its stream's newest.
    pub fn commit(&mut self, a: Authentic) {
        match a.signed {
            Some((stream, ts)) => {
                let window = self.replay_window;
                self.replay
                    .entry(stream)
                    .or_insert_with(|| StreamState::new(ts))
                    .record(ts, window);
                self.stats.signed_ok += 1;
            }
            None => self.stats.unsigned_accepted += 1,
        }
    }

    fn verify_inner(&self, frame: &RawFrame, now_unix_micros: u64) -> Result<Authentic, Reject> {
        let unsigned = |reason| {
            if self.accept_unsigned {
                Ok(Authentic { signed: None })
            } else {
                Err(reason)
            }
        };
        if frame.version() == MavlinkVersion::V1 {
            return unsigned(Reject::Mavlink1);
        }
        let Some(sig) = frame.signature() else {
            return unsigned(Reject::Unsigned);
        };
        // Signature first: only an authentic frame may say anything about a
        // stream's timestamps, and a forged one is counted as what it is.
        let bytes = frame.bytes();
        let split = bytes.len() - SIGNATURE_VALUE_LEN;
        if !ct_eq(&signature_of(&self.key, &bytes[..split]), &bytes[split..]) {
            return Err(Reject::BadSignature);
        }
        if sig.timestamp < self.not_before {
            return Err(Reject::TooOld);
        }
        let stream = (frame.sysid(), frame.compid(), sig.link_id);
        match self.replay.get(&stream) {
            Some(state) if !state.fresh(sig.timestamp, self.replay_window) => {
                return Err(Reject::Replay)
            }
            // Only the receiver's own clock sets the bar, not the newest
            // timestamp seen from others: a sender whose clock runs ahead must
            // not lock every other vehicle out.
            None if sig.timestamp.saturating_add(NEW_STREAM_WINDOW)
                < timestamp_from_unix_micros(now_unix_micros) =>
            {
                return Err(Reject::TooOld)
            }
            _ => {}
        }
        Ok(Authentic {
            signed: Some((stream, sig.timestamp)),
        })
    }

    /// The newest timestamp accepted from a stream, if any.
    pub fn last_timestamp(&self, sysid: u8, compid: u8, link_id: u8) -> Option<u64> {
        self.replay.get(&(sysid, compid, link_id)).map(|s| s.newest)
    }

    /// Counters so far.
    pub fn stats(&self) -> VerifierStats {
        self.stats
    }
}

/// Compare without an early exit, so response timing does not tell a forger
/// how many leading signature bytes were right.
fn ct_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::FrameParser;
    use crate::test_util::heartbeat;
    use mavlink::dialects::common::{
        MavFrame, PositionTargetTypemask, SET_POSITION_TARGET_LOCAL_NED_DATA,
    };
    use mavlink::{MAVLinkV2MessageRaw, MavHeader, Message, SigningConfig, SigningData};
    use proptest::prelude::*;

    /// 2025-01-01 00:00:00 UTC in UNIX microseconds.
    const JAN_2025_US: u64 = 1_735_689_600_000_000;
    /// The same instant as a signing timestamp.
    const JAN_2025_TS: u64 = (1_735_689_600 - SIGNING_EPOCH_UNIX_SECS) * 100_000;

    fn test_key() -> SigningKey {
        SigningKey::from_passphrase("formation-test")
    }

    fn unhex(s: &str) -> Vec<u8> {
        (0..s.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
            .collect()
    }

    fn setpoint() -> MavMessage {
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: 1000,
            x: 1.5,
            y: -2.25,
            z: 0.0,
            vx: 0.5,
            vy: 0.0,
            vz: 0.0,
            afx: 0.0,
            afy: 0.0,
            afz: 0.0,
            yaw: 0.0,
            yaw_rate: 0.0,
            type_mask: PositionTargetTypemask::from_bits_truncate(0x0DC0),
            target_system: 2,
            target_component: 1,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        })
    }

    /// Frames produced by pymavlink 2.4.50 with key = sha256(b"formation-test"):
    ///
    /// ```text
    /// mav = common.MAVLink(None, srcSystem=255, srcComponent=190); mav.seq = 7
    /// mav.signing.secret_key = key; mav.signing.link_id = 3
    /// mav.signing.timestamp = JAN_2025_TS; mav.signing.sign_outgoing = True
    /// mav.heartbeat_encode(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0,
    ///                      MAV_STATE_ACTIVE, 3).pack(mav)
    /// ```
    /// and, from sysid 1 / compid 1, seq 42, link 0, timestamp JAN_2025_TS +
    /// 12345, `set_position_target_local_ned_encode(1000, 2, 1,
    /// MAV_FRAME_LOCAL_NED, 0x0DC0, 1.5, -2.25, 0, 0.5, 0, ...)`.
    const PYMAVLINK_HEARTBEAT: &str =
        "fd09010007ffbe00000000000000060800040399020300b00795b41c20aee2f54d61";
    const PYMAVLINK_SETPOINT: &str = "fd3501002a0101540000e80300000000c03f000010c0000000\
        000000003f000000000000000000000000000000000000000000000000000000\
        00c00d02010127380039e00795b41c05b6eb45120d";

    #[test]
    fn passphrase_key_matches_sha256() {
        let expect = unhex("c4f2b75acd97637865a500b3de2cfa52c8c532548f58bdb04b26bee639a8bc9a");
        assert_eq!(test_key().as_bytes()[..], expect[..]);
    }

    #[test]
    fn golden_signature_against_independent_sha256() {
        let mut s = Signer::new(test_key(), 3);
        let now = JAN_2025_US;
        let f = s.encode_signed(&heartbeat(), 255, 190, 7, now);
        assert_eq!(f.len(), 21 + 13);
        assert_eq!(f[2], IFLAG_SIGNED);
        // The CRC is over the header with the flag set.
        let crc = mavlink::calculate_crc(&f[1..19], 50);
        assert_eq!(f[19..21], crc.to_le_bytes());
        assert_eq!(f[21], 3);
        assert_eq!(f[22..28], JAN_2025_TS.to_le_bytes()[..6]);
        // SHA-256 over key ‖ the exact 28 bytes before the signature value.
        let mut h = Sha256::new();
        h.update(test_key().as_bytes());
        h.update(&f[..28]);
        assert_eq!(f[28..], h.finalize()[..6]);
        // Everything but flag and CRC is the unsigned frame unchanged.
        let plain = encode_v2(&heartbeat(), 255, 190, 7);
        assert_eq!(f[3..19], plain[3..19]);
    }

    #[test]
    fn matches_pymavlink_byte_for_byte() {
        let mut gcs = Signer::new(test_key(), 3);
        let hb = gcs.encode_signed(&heartbeat(), 255, 190, 7, JAN_2025_US);
        assert_eq!(hb, unhex(PYMAVLINK_HEARTBEAT));

        let mut veh = Signer::new(test_key(), 0);
        let sp = veh.encode_signed(&setpoint(), 1, 1, 42, JAN_2025_US + 123_450);
        assert_eq!(sp, unhex(PYMAVLINK_SETPOINT));

        let mut v = Verifier::new(test_key(), false);
        for golden in [PYMAVLINK_HEARTBEAT, PYMAVLINK_SETPOINT] {
            let f = RawFrame::parse(&unhex(golden)).unwrap();
            assert_eq!(v.check(&f, JAN_2025_US), Ok(()));
        }
        assert_eq!(v.last_timestamp(255, 190, 3), Some(JAN_2025_TS));
        assert_eq!(v.last_timestamp(1, 1, 0), Some(JAN_2025_TS + 12345));
    }

    #[test]
    fn matches_rust_mavlink_signing() {
        // Theirs, with the timestamp and link id we choose, must equal ours.
        let mut raw = MAVLinkV2MessageRaw::new();
        let header = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 42,
        };
        raw.serialize_message_for_signing(header, &setpoint());
        *raw.signature_link_id_mut() = 5;
        raw.signature_timestamp_bytes_mut()
            .copy_from_slice(&JAN_2025_TS.to_le_bytes()[..6]);
        let mut value = [0u8; 6];
        raw.calculate_signature(test_key().as_bytes(), &mut value);
        raw.signature_value_mut().copy_from_slice(&value);
        let mut s = Signer::new(test_key(), 5);
        assert_eq!(
            s.encode_signed(&setpoint(), 1, 1, 42, JAN_2025_US),
            raw.raw_bytes()
        );

        // Ours verified by theirs. Their verifier reads the wall clock, so
        // use a timestamp that cannot be a minute behind it.
        let year_2100_us = 4_102_444_800_000_000;
        let theirs =
            SigningData::from_config(SigningConfig::new(*test_key().as_bytes(), 0, false, false));
        let ours = s.encode_signed(&setpoint(), 1, 1, 43, year_2100_us);
        let mut raw_ours = MAVLinkV2MessageRaw::new();
        raw_ours.as_mut_slice()[..ours.len()].copy_from_slice(&ours);
        assert!(theirs.verify_signature(&raw_ours));
        // And theirs refuses the same frame with one payload byte changed.
        raw_ours.as_mut_slice()[12] ^= 1;
        assert!(!theirs.verify_signature(&raw_ours));

        // Theirs (signed at the wall clock) verified by ours.
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message_for_signing(header, &heartbeat());
        let sender =
            SigningData::from_config(SigningConfig::new(*test_key().as_bytes(), 9, true, false));
        sender.sign_message(&mut raw);
        let now = crate::clock::unix_micros_now();
        let mut v = Verifier::new(test_key(), false);
        let f = RawFrame::parse(raw.raw_bytes()).unwrap();
        assert_eq!(f.signature().unwrap().link_id, 9);
        assert_eq!(v.check(&f, now), Ok(()));
    }

    #[test]
    fn framer_numbers_frames_and_signs_them() {
        let mut plain = Framer::new(1, 1, None);
        let mut enc = crate::frame::FrameEncoder::new(1, 1);
        for _ in 0..2 {
            assert_eq!(
                plain.frame(&heartbeat(), JAN_2025_US),
                enc.encode(&heartbeat())
            );
        }
        let mut signed = Framer::new(3, 7, Some(Signer::new(test_key(), 0)));
        assert!(signed.signs() && !plain.signs());
        let mut v = Verifier::new(test_key(), false);
        for seq in 0..3u8 {
            let f = RawFrame::parse(&signed.frame(&heartbeat(), JAN_2025_US)).unwrap();
            assert_eq!((f.seq(), f.sysid(), f.compid()), (seq, 3, 7));
            assert_eq!(v.check(&f, JAN_2025_US), Ok(()));
        }
    }

    #[test]
    fn sign_existing_frame_equals_encode_signed() {
        let plain = encode_v2(&setpoint(), 1, 1, 3);
        let mut a = Signer::new(test_key(), 2);
        let mut b = Signer::new(test_key(), 2);
        assert_eq!(
            a.sign(&plain, JAN_2025_US).unwrap(),
            b.encode_signed(&setpoint(), 1, 1, 3, JAN_2025_US)
        );
        let signed = a.sign(&plain, JAN_2025_US).unwrap();
        assert_eq!(a.sign(&signed, JAN_2025_US), Err(SignError::AlreadySigned));
        let v1 = [0xFE, 9, 3, 1, 1, 0, 1, 0, 0, 0, 10, 8, 0, 4, 3, 0, 0];
        let mut v1 = v1.to_vec();
        let crc = mavlink::calculate_crc(&v1[1..15], 50);
        v1[15..].copy_from_slice(&crc.to_le_bytes());
        assert_eq!(a.sign(&v1, JAN_2025_US), Err(SignError::Mavlink1));
        assert!(matches!(
            a.sign(&plain[..plain.len() - 1], JAN_2025_US),
            Err(SignError::Frame(FrameError::Truncated { .. }))
        ));
    }

    #[test]
    fn timestamps_strictly_increase_when_clock_stalls_or_goes_back() {
        let mut s = Signer::new(test_key(), 0);
        let a = s.next_timestamp(JAN_2025_US);
        let b = s.next_timestamp(JAN_2025_US);
        let c = s.next_timestamp(JAN_2025_US - 1_000_000);
        let d = s.next_timestamp(JAN_2025_US + 1_000_000);
        assert_eq!((a, b, c), (JAN_2025_TS, JAN_2025_TS + 1, JAN_2025_TS + 2));
        assert_eq!(d, JAN_2025_TS + 100_000);
        // A stalled clock still yields frames the receiver takes.
        let mut v = Verifier::new(test_key(), false);
        for seq in 0..5 {
            let f = s.encode_signed(&heartbeat(), 1, 1, seq, JAN_2025_US);
            assert_eq!(v.check(&RawFrame::parse(&f).unwrap(), JAN_2025_US), Ok(()));
        }
        assert_eq!(timestamp_from_unix_micros(0), 0);
        assert_eq!(timestamp_from_unix_micros(u64::MAX), MAX_TIMESTAMP);
    }

    fn parsed(bytes: &[u8]) -> RawFrame {
        RawFrame::parse(bytes).unwrap()
    }

    #[test]
    fn rejects_are_classified_and_counted() {
        let now = JAN_2025_US;
        let mut s = Signer::new(test_key(), 1);
        let mut v = Verifier::new(test_key(), false);

        let unsigned = encode_v2(&heartbeat(), 1, 1, 0);
        assert_eq!(v.check(&parsed(&unsigned), now), Err(Reject::Unsigned));

        let mut v1 = vec![0xFE, 9, 3, 1, 1, 0, 1, 0, 0, 0, 10, 8, 0, 4, 3];
        let crc = mavlink::calculate_crc(&v1[1..], 50);
        v1.extend_from_slice(&crc.to_le_bytes());
        assert_eq!(v.check(&parsed(&v1), now), Err(Reject::Mavlink1));

        let mut other = Signer::new(SigningKey::from_passphrase("not-ours"), 1);
        let forged = other.encode_signed(&heartbeat(), 1, 1, 0, now);
        assert_eq!(v.check(&parsed(&forged), now), Err(Reject::BadSignature));

        let good = s.encode_signed(&heartbeat(), 1, 1, 1, now);
        assert_eq!(v.check(&parsed(&good), now), Ok(()));
        assert_eq!(v.check(&parsed(&good), now), Err(Reject::Replay));

        // A payload byte changed after signing, CRC fixed up so the parser
        // lets it through: only the signature catches it.
        let mut tampered = s.encode_signed(&setpoint(), 1, 1, 2, now);
        tampered[14] ^= 0x40;
        let end = tampered.len() - SIGNATURE_LEN;
        let crc = mavlink::calculate_crc(&tampered[1..end - 2], MavMessage::extra_crc(84));
        tampered[end - 2..end].copy_from_slice(&crc.to_le_bytes());
        assert_eq!(v.check(&parsed(&tampered), now), Err(Reject::BadSignature));

        // A forged frame did not touch the stream's replay state.
        assert_eq!(v.last_timestamp(1, 1, 1), Some(JAN_2025_TS));

        let st = v.stats();
        assert_eq!(
            (
                st.signed_ok,
                st.rejected.unsigned,
                st.rejected.mavlink1,
                st.rejected.bad_signature,
                st.rejected.replay
            ),
            (1, 1, 1, 2, 1)
        );
        assert_eq!(st.rejected(), 5);
        assert_eq!(st.count(Reject::BadSignature), 2);
    }

    #[test]
    fn accept_unsigned_lets_unsigned_through_but_still_checks_signed() {
        let now = JAN_2025_US;
        let mut v = Verifier::new(test_key(), true);
        assert_eq!(
            v.check(&parsed(&encode_v2(&heartbeat(), 1, 1, 0)), now),
            Ok(())
        );
        let mut other = Signer::new(SigningKey::from_passphrase("not-ours"), 0);
        let forged = other.encode_signed(&heartbeat(), 1, 1, 0, now);
        assert_eq!(v.check(&parsed(&forged), now), Err(Reject::BadSignature));
        assert_eq!(
            (
                v.stats().unsigned_accepted,
                v.stats().rejected.bad_signature
            ),
            (1, 1)
        );
    }

    #[test]
    fn replay_state_is_per_sysid_compid_link() {
        let now = JAN_2025_US;
        let mut v = Verifier::new(test_key(), false);
        // Two links and two vehicles may all use the same timestamp.
        for (sys, link) in [(1, 0), (1, 1), (2, 0)] {
            let f = Signer::new(test_key(), link).encode_signed(&heartbeat(), sys, 1, 0, now);
            assert_eq!(v.check(&parsed(&f), now), Ok(()), "sys {sys} link {link}");
        }
        // An older timestamp on a known stream is a replay even if recent.
        let f = Signer::new(test_key(), 0).encode_signed(&heartbeat(), 1, 1, 1, now - 10);
        assert_eq!(v.check(&parsed(&f), now), Err(Reject::Replay));
    }

    #[test]
    fn a_replay_window_takes_each_unseen_older_frame_once() {
        let now = JAN_2025_US;
        let mut v =
            Verifier::new(test_key(), false).with_replay_window(std::time::Duration::from_secs(2));
        let mk = |t| parsed(&Signer::new(test_key(), 0).encode_signed(&heartbeat(), 1, 1, 0, t));
        // Sent at 0, 20, 40 ms; 40 overtakes the others.
        assert_eq!(v.check(&mk(now + 40_000), now), Ok(()));
        assert_eq!(v.check(&mk(now), now), Ok(()));
        assert_eq!(v.check(&mk(now + 20_000), now), Ok(()));
        for t in [now, now + 20_000, now + 40_000] {
            assert_eq!(v.check(&mk(t), now), Err(Reject::Replay), "{t}");
        }
        assert_eq!(v.last_timestamp(1, 1, 0), Some(JAN_2025_TS + 4_000));
        // More than the window behind the newest: refused, seen or not.
        assert_eq!(v.check(&mk(now + 3_000_000), now), Ok(()));
        assert_eq!(v.check(&mk(now + 30_000), now), Err(Reject::Replay));
        assert_eq!(v.check(&mk(now + 1_000_010), now), Ok(()));
        // Without a window, as the spec says, only newer frames.
        let mut strict = Verifier::new(test_key(), false);
        assert_eq!(strict.check(&mk(now + 40_000), now), Ok(()));
        assert_eq!(strict.check(&mk(now), now), Err(Reject::Replay));
    }

    #[test]
    fn a_replay_window_remembers_a_bounded_number_of_frames() {
        let now = JAN_2025_US;
        let mut v =
            Verifier::new(test_key(), false).with_replay_window(std::time::Duration::from_secs(60));
        let mk = |t| parsed(&Signer::new(test_key(), 0).encode_signed(&heartbeat(), 1, 1, 0, t));
        let n = MAX_WINDOW_TIMESTAMPS as u64 + 100;
        assert_eq!(v.check(&mk(now + 10 * (n + 1)), now), Ok(()));
        for k in 0..n {
            assert_eq!(v.check(&mk(now + 10 * k), now), Ok(()), "{k}");
        }
        let state = &v.replay[&(1, 1, 0)];
        assert_eq!(state.seen.len(), MAX_WINDOW_TIMESTAMPS);
        // What had to be forgotten is refused from then on.
        assert_eq!(v.check(&mk(now + 10 * 50), now), Err(Reject::Replay));
    }

    #[test]
    fn new_stream_window_is_one_minute_of_the_receivers_clock() {
        let ts_now = JAN_2025_US;
        let minute = 60_000_000;
        let mut v = Verifier::new(test_key(), false);
        let mk =
            |sys, t| parsed(&Signer::new(test_key(), 0).encode_signed(&heartbeat(), sys, 1, 0, t));
        // Exactly a minute behind, and any time ahead, are legitimate firsts.
        assert_eq!(v.check(&mk(1, ts_now - minute), ts_now), Ok(()));
        assert_eq!(v.check(&mk(2, ts_now + 3600 * 1_000_000), ts_now), Ok(()));
        // Another sender's clock running ahead does not raise the bar.
        assert_eq!(v.check(&mk(3, ts_now - 1_000_000), ts_now), Ok(()));
        assert_eq!(
            v.check(&mk(4, ts_now - minute - 10), ts_now),
            Err(Reject::TooOld)
        );
        // A receiver whose clock is unset (before 2015) takes any first frame.
        assert_eq!(
            v.check(&mk(5, SIGNING_EPOCH_UNIX_SECS * 1_000_000), 0),
            Ok(())
        );
        // The rule is only for new streams: once known, only order matters.
        assert_eq!(
            v.check(&mk(1, ts_now - minute + 10), ts_now + minute),
            Ok(())
        );
        assert_eq!(v.stats().rejected.too_old, 1);
    }

    #[test]
    fn key_formats_and_errors() {
        let hex = "C4F2b75acd97637865a500b3de2cfa52c8c532548f58bdb04b26bee639a8bc9a";
        assert_eq!(SigningKey::from_hex(hex).unwrap(), test_key());
        assert!(matches!(
            SigningKey::from_hex(&hex[1..]),
            Err(KeyError::HexLength(63))
        ));
        let bad = format!("{}g", &hex[..63]);
        let e = SigningKey::from_hex(&bad).unwrap_err();
        assert!(matches!(e, KeyError::HexDigit(63)));
        assert!(!e.to_string().contains(&hex[..8]));

        assert_eq!(
            SigningKey::from_key_text(&format!("  {hex}\n")),
            Some(test_key())
        );
        assert_eq!(
            SigningKey::from_key_text("formation-test\n"),
            Some(test_key())
        );
        // 64 characters that are not all hex: a passphrase.
        let p = "z".repeat(64);
        assert_eq!(
            SigningKey::from_key_text(&p),
            Some(SigningKey::from_passphrase(&p))
        );
        assert_eq!(SigningKey::from_key_text(" \n\t"), None);
    }

    #[test]
    fn load_reads_hex_or_passphrase_and_names_the_file() {
        let dir = std::env::temp_dir().join(format!("formation-signing-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let hex_file = dir.join("hex.key");
        std::fs::write(&hex_file, format!("{}\n", "ab".repeat(32))).unwrap();
        assert_eq!(
            SigningKey::load(&hex_file).unwrap(),
            SigningKey::from_bytes([0xAB; 32])
        );
        let pass_file = dir.join("pass.key");
        std::fs::write(&pass_file, "formation-test\r\n").unwrap();
        assert_eq!(SigningKey::load(&pass_file).unwrap(), test_key());
        let empty = dir.join("empty.key");
        std::fs::write(&empty, "\n").unwrap();
        let e = SigningKey::load(&empty).unwrap_err();
        assert!(e.to_string().contains("empty.key"), "{e}");
        let binary = dir.join("binary.key");
        std::fs::write(&binary, [0xFF, 0xFE]).unwrap();
        assert!(matches!(
            SigningKey::load(&binary),
            Err(KeyError::NotText { .. })
        ));
        let missing = dir.join("missing.key");
        let e = SigningKey::load(&missing).unwrap_err();
        assert!(e.to_string().contains("missing.key"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn key_is_never_printed() {
        let key = test_key();
        let hex: String = key.as_bytes().iter().map(|b| format!("{b:02x}")).collect();
        let s = Signer::new(key.clone(), 0);
        let v = Verifier::new(key.clone(), false);
        for text in [
            format!("{key:?}"),
            format!("{key}"),
            format!("{key:#?}"),
            format!("{s:?}"),
            format!("{v:?}"),
        ] {
            assert!(!text.to_lowercase().contains(&hex[..12]), "{text}");
            // Nor as a Debug byte list.
            assert!(!text.contains(&format!("{}", key.as_bytes()[0])), "{text}");
        }
        assert_eq!(format!("{key}"), "SigningKey(<redacted>)");
        assert_eq!(key.fingerprint().len(), 8);
        assert!(!hex.contains(&key.fingerprint()));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        #[test]
        fn arbitrary_bytes_through_parser_and_verifier_never_panic(
            chunks in proptest::collection::vec(
                proptest::collection::vec(any::<u8>(), 0..300), 0..6),
            now in any::<u64>(),
            accept_unsigned in any::<bool>()) {
            let mut p = FrameParser::new();
            let mut v = Verifier::new(test_key(), accept_unsigned);
            let mut n = 0;
            for c in &chunks {
                p.push(c);
                for f in p.by_ref() {
                    let _ = v.check(&f, now);
                    n += 1;
                }
            }
            let st = v.stats();
            prop_assert_eq!(st.signed_ok + st.unsigned_accepted + st.rejected(), n);
        }

        #[test]
        fn any_single_byte_change_is_never_accepted(
            pos in 0usize..78, flip in 1u8..=255, seq in any::<u8>()) {
            let now = JAN_2025_US;
            let mut s = Signer::new(test_key(), 0);
            let good = s.encode_signed(&setpoint(), 1, 1, seq, now);
            prop_assert_eq!(good.len(), 78);
            let mut bad = good.clone();
            bad[pos] ^= flip;
            let mut v = Verifier::new(test_key(), false);
            let mut p = FrameParser::new();
            p.push(&bad);
            for f in p.finish() {
                prop_assert!(v.check(&f, now).is_err(), "accepted with byte {} changed", pos);
            }
        }
    }
}
