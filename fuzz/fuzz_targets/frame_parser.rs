//! The MAVLink splitter alone, on arbitrary bytes in arbitrary chunks: it must never panic,
//! never buffer more than one maximal frame, account for every byte (frames out + bytes
//! discarded + bytes pending = bytes in), and only yield frames that validate again on their
//! own and whose accessors and decoder do not panic.
//!
//! Input layout: see `common.rs` (only the seed, bytes 2-3, is used: it picks the chunks).

#![no_main]

mod common;

use common::{for_each_frame, Header, Rng};
use libfuzzer_sys::fuzz_target;
use proto::frame::{FrameParser, RawFrame};

fuzz_target!(|data: &[u8]| {
    let Some((h, stream)) = Header::split(data) else {
        return;
    };

    // Chunked, as a stream transport delivers it.
    let mut chunked = Vec::new();
    for_each_frame(stream, &mut Rng::new(h.seed), |f, _| {
        assert_eq!(RawFrame::parse(f.bytes()).as_ref(), Ok(f));
        let _ = (
            f.version(),
            f.seq(),
            f.sysid(),
            f.compid(),
            f.msgid(),
            f.header(),
        );
        let _ = (f.payload(), f.signature(), f.is_signed(), f.target_system());
        if let Ok(msg) = f.decode() {
            // What decodes re-encodes to a frame that parses.
            let again = proto::frame::encode_v2(&msg, f.sysid(), f.compid(), f.seq());
            assert!(RawFrame::parse(&again).is_ok());
        }
        chunked.push(f.bytes().to_vec());
    });

    // All at once, as one datagram: the same frames, and every byte accounted for.
    let mut p = FrameParser::new();
    p.push(stream);
    let whole: Vec<Vec<u8>> = p.finish().into_iter().map(RawFrame::into_bytes).collect();
    let s = p.stats();
    let out: usize = whole.iter().map(Vec::len).sum();
    assert_eq!(s.bytes_discarded as usize + out, stream.len());
    assert_eq!(s.frames_ok as usize, whole.len());
    assert_eq!(whole, chunked);
});
