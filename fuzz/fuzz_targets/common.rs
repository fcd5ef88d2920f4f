//! What the receive-path targets share: the layout of a fuzz input, the chunking of its byte
//! stream, and the key and wall clock that signed seeds are made with.
//!
//! A fuzz input is a 4-byte header followed by the bytes "received":
//!
//! | byte | meaning |
//! |------|---------|
//! | 0    | flags: bit 0 signing on, bit 1 accept unsigned frames too (with bit 0), bits 2-3 target-specific, bits 4-7 unused |
//! | 1    | time scale: the largest time step between two frames, in ms (gcs), or the largest number of 1 ms vehicle steps after a frame (vehicle) |
//! | 2, 3 | seed of the generator that picks chunk sizes and time steps |
//! | 4..  | the byte stream, pushed into a `FrameParser` in chunks of 1 to 128 bytes |

#![allow(dead_code)]

use proto::frame::{FrameParser, RawFrame};
use proto::signing::{SigningKey, Verifier};

/// Passphrase of the key the targets verify with and signed seeds are signed with.
pub const PASSPHRASE: &str = "fuzz";

/// Wall clock [µs since the Unix epoch] at station or vehicle time 0, for signature
/// timestamps. Seeds are signed near this instant so that they are not "too old".
pub const BASE_UNIX_MICROS: u64 = 1_800_000_000_000_000;

/// Length of the header before the byte stream.
pub const HEADER_LEN: usize = 4;

/// The header of a fuzz input.
#[derive(Debug, Clone, Copy)]
pub struct Header {
    /// Byte 0.
    pub flags: u8,
    /// Byte 1.
    pub scale: u8,
    /// Bytes 2 and 3.
    pub seed: u16,
}

impl Header {
    /// Splits `data` into its header and byte stream; `None` when it is too short.
    pub fn split(data: &[u8]) -> Option<(Header, &[u8])> {
        if data.len() < HEADER_LEN {
            return None;
        }
        let h = Header {
            flags: data[0],
            scale: data[1],
            seed: u16::from_le_bytes([data[2], data[3]]),
        };
        Some((h, &data[HEADER_LEN..]))
    }

    /// The header bytes, for seed generation.
    pub fn bytes(&self) -> [u8; HEADER_LEN] {
        let s = self.seed.to_le_bytes();
        [self.flags, self.scale, s[0], s[1]]
    }

    /// The verifier the flags ask for.
    pub fn verifier(&self) -> Option<Verifier> {
        (self.flags & 1 != 0).then(|| Verifier::new(key(), self.flags & 2 != 0))
    }

    /// Bits 2-3 of the flags.
    pub fn mode(&self) -> u8 {
        (self.flags >> 2) & 3
    }
}

/// The shared key.
pub fn key() -> SigningKey {
    SigningKey::from_passphrase(PASSPHRASE)
}

/// A small deterministic generator (xorshift32), so an input always replays the same way.
#[derive(Debug, Clone)]
pub struct Rng(u32);

impl Rng {
    /// Seeded from the header; never the all-zero state.
    pub fn new(seed: u16) -> Self {
        Rng(0x9E37_79B9 ^ seed as u32)
    }

    /// The next value.
    pub fn next(&mut self) -> u32 {
        let mut x = self.0;
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        self.0 = x;
        x
    }

    /// A value in `0..=max`.
    pub fn upto(&mut self, max: u32) -> u32 {
        self.next() % (max + 1)
    }
}

/// Feeds `stream` through a `FrameParser` in chunks of 1 to 128 bytes chosen by `rng`,
/// handing every frame to `on_frame` as soon as it is complete, then flushes the parser as a
/// transport does at the end of a datagram. Checks the parser's own invariants on the way.
pub fn for_each_frame(stream: &[u8], rng: &mut Rng, mut on_frame: impl FnMut(&RawFrame, &mut Rng)) {
    let mut parser = FrameParser::new();
    let mut rest = stream;
    while !rest.is_empty() {
        let n = (1 + rng.upto(127) as usize).min(rest.len());
        let (chunk, tail) = rest.split_at(n);
        rest = tail;
        parser.push(chunk);
        while let Some(frame) = parser.next_frame() {
            on_frame(&frame, rng);
        }
        assert!(parser.pending_len() <= proto::frame::MAX_FRAME_LEN);
    }
    for frame in parser.finish() {
        on_frame(&frame, rng);
    }
    assert_eq!(parser.pending_len(), 0);
}
