//! Telemetry logs in the `.tlog` layout that MAVProxy, pymavlink and
//! QGroundControl read: for each frame an 8-byte big-endian u64 UNIX time in
//! microseconds, then the frame's raw bytes, with nothing in between.
//!
//! The writer buffers; the caller chooses when to flush (the runtime flushes
//! at least once a second so a crash loses at most a second of log), and it
//! flushes on drop. It never reads the clock: the caller passes each record's
//! time (from [`crate::clock::unix_micros_now`] in the I/O shells).

use std::fs::File;
use std::io::{self, BufReader, BufWriter, Read, Write};
use std::path::Path;

use crate::frame::{FrameError, RawFrame, SIGNATURE_LEN, STX_V1, STX_V2};

/// Why a log could not be read further.
#[derive(Debug, thiserror::Error)]
pub enum TlogError {
    /// The underlying reader failed.
    #[error("tlog read failed")]
    Io(#[from] io::Error),
    /// A record's bytes are not a valid frame, so the layout is lost from here on.
    #[error("tlog record at byte {offset} is not a valid frame")]
    BadFrame {
        /// Offset of the record's timestamp in the file.
        offset: u64,
        /// What was wrong with the frame.
        source: FrameError,
    },
}

/// Appends frames to a `.tlog`. Dropping it flushes (through the inner
/// `BufWriter`, which ignores errors there; call [`TlogWriter::flush`] to see them).
#[derive(Debug)]
pub struct TlogWriter<W: Write> {
    out: BufWriter<W>,
}

impl TlogWriter<File> {
    /// Create (or truncate) the log file at `path`.
    pub fn create(path: impl AsRef<Path>) -> io::Result<Self> {
        Ok(Self::new(File::create(path)?))
    }
}

impl<W: Write> TlogWriter<W> {
    /// A writer over any byte sink.
    pub fn new(inner: W) -> Self {
        TlogWriter {
            out: BufWriter::new(inner),
        }
    }

    /// Log `frame` (raw bytes) received at `unix_micros`.
    pub fn write(&mut self, unix_micros: u64, frame: &[u8]) -> io::Result<()> {
        self.out.write_all(&unix_micros.to_be_bytes())?;
        self.out.write_all(frame)
    }

    /// Push buffered records to the sink.
    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    /// Flush and return the sink.
    pub fn into_inner(self) -> io::Result<W> {
        self.out.into_inner().map_err(|e| e.into_error())
    }
}

/// One log record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TlogRecord {
    /// Microseconds since the UNIX epoch.
    pub unix_micros: u64,
    /// The frame.
    pub frame: RawFrame,
}

/// Iterates the records of a `.tlog`, stopping cleanly at a cut-off end.
#[derive(Debug)]
pub struct TlogReader<R: Read> {
    input: R,
    offset: u64,
    truncated: bool,
    failed: bool,
}

impl TlogReader<BufReader<File>> {
    /// Open the log file at `path`.
    pub fn open(path: impl AsRef<Path>) -> io::Result<Self> {
        Ok(Self::new(BufReader::new(File::open(path)?)))
    }
}

impl<R: Read> TlogReader<R> {
    /// A reader over any byte source.
    pub fn new(input: R) -> Self {
        TlogReader {
            input,
            offset: 0,
            truncated: false,
            failed: false,
        }
    }

    /// True once the reader met a record cut short by the end of the input
    /// (a log whose writer died mid-frame).
    pub fn truncated(&self) -> bool {
        self.truncated
    }

    /// Read up to `buf.len()` bytes; returns how many were read before EOF.
    fn fill(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let mut n = 0;
        while n < buf.len() {
            match self.input.read(&mut buf[n..]) {
                Ok(0) => break,
                Ok(k) => n += k,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e),
            }
        }
        Ok(n)
    }

    fn read_record(&mut self) -> Result<Option<TlogRecord>, TlogError> {
        let start = self.offset;
        let mut ts = [0u8; 8];
        let n = self.fill(&mut ts)?;
        if n == 0 {
            return Ok(None);
        }
        if n < 8 {
            self.truncated = true;
            return Ok(None);
        }
        // Start marker and length (plus flags for MAVLink 2) fix the size.
        let mut head = [0u8; 3];
        if self.fill(&mut head[..2])? < 2 {
            self.truncated = true;
            return Ok(None);
        }
        let (fixed, sig) = match head[0] {
            STX_V1 => (1 + 5 + 2, 0),
            STX_V2 => {
                if self.fill(&mut head[2..3])? < 1 {
                    self.truncated = true;
                    return Ok(None);
                }
                let sig = if head[2] & crate::frame::IFLAG_SIGNED != 0 {
                    SIGNATURE_LEN
                } else {
                    0
                };
                (1 + 9 + 2, sig)
            }
            _ => {
                return Err(TlogError::BadFrame {
                    offset: start,
                    source: FrameError::NoStartMarker,
                })
            }
        };
        let have = if head[0] == STX_V2 { 3 } else { 2 };
        let total = fixed + head[1] as usize + sig;
        let mut bytes = vec![0u8; total];
        bytes[..have].copy_from_slice(&head[..have]);
        if self.fill(&mut bytes[have..])? < total - have {
            self.truncated = true;
            return Ok(None);
        }
        self.offset += 8 + total as u64;
        let frame = RawFrame::parse(&bytes).map_err(|source| TlogError::BadFrame {
            offset: start,
            source,
        })?;
        Ok(Some(TlogRecord {
            unix_micros: u64::from_be_bytes(ts),
            frame,
        }))
    }
}

impl<R: Read> Iterator for TlogReader<R> {
    type Item = Result<TlogRecord, TlogError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed || self.truncated {
            return None;
        }
        match self.read_record() {
            Ok(r) => r.map(Ok),
            Err(e) => {
                // After a bad record the boundaries are unknown: stop.
                self.failed = true;
                Some(Err(e))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::encode_v2;
    use mavlink::dialects::common::{MavMessage, TIMESYNC_DATA};

    fn frames() -> Vec<Vec<u8>> {
        (0..4)
            .map(|i| {
                encode_v2(
                    &MavMessage::TIMESYNC(TIMESYNC_DATA {
                        tc1: i,
                        ts1: 99,
                        ..Default::default()
                    }),
                    1,
                    1,
                    i as u8,
                )
            })
            .collect()
    }

    fn log() -> Vec<u8> {
        let mut w = TlogWriter::new(Vec::new());
        for (i, f) in frames().iter().enumerate() {
            w.write(1_700_000_000_000_000 + i as u64, f).unwrap();
        }
        w.into_inner().unwrap()
    }

    #[test]
    fn layout_is_big_endian_micros_then_frame() {
        let bytes = log();
        let f0 = &frames()[0];
        assert_eq!(&bytes[..8], &1_700_000_000_000_000u64.to_be_bytes());
        assert_eq!(&bytes[8..8 + f0.len()], &f0[..]);
        let total: usize = frames().iter().map(|f| f.len() + 8).sum();
        assert_eq!(bytes.len(), total);
    }

    #[test]
    fn reads_back_every_record() {
        let bytes = log();
        let mut r = TlogReader::new(&bytes[..]);
        let got: Vec<_> = r.by_ref().map(Result::unwrap).collect();
        assert_eq!(got.len(), 4);
        for (i, rec) in got.iter().enumerate() {
            assert_eq!(rec.unix_micros, 1_700_000_000_000_000 + i as u64);
            assert_eq!(rec.frame.bytes(), &frames()[i][..]);
        }
        assert!(!r.truncated());
    }

    #[test]
    fn cut_at_any_byte_parses_up_to_the_cut() {
        let bytes = log();
        let ends: Vec<usize> = frames()
            .iter()
            .scan(0, |acc, f| {
                *acc += 8 + f.len();
                Some(*acc)
            })
            .collect();
        for cut in 0..bytes.len() {
            let mut r = TlogReader::new(&bytes[..cut]);
            let n = r.by_ref().map(Result::unwrap).count();
            let whole = ends.iter().filter(|&&e| e <= cut).count();
            assert_eq!(n, whole, "cut at {cut}");
            assert_eq!(r.truncated(), !ends.contains(&cut) && cut != 0);
        }
    }

    #[test]
    fn file_round_trip_flushes_on_drop() {
        let dir = std::env::temp_dir().join(format!("proto-tlog-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.tlog");
        {
            let mut w = TlogWriter::create(&path).unwrap();
            w.write(1_700_000_000_000_001, &frames()[1]).unwrap();
        }
        let recs: Vec<_> = TlogReader::open(&path).unwrap().collect();
        assert_eq!(recs.len(), 1);
        let rec = recs[0].as_ref().unwrap();
        assert_eq!(rec.frame.bytes(), &frames()[1][..]);
        assert_eq!(rec.unix_micros, 1_700_000_000_000_001);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn garbage_record_is_an_error_then_stops() {
        let mut bytes = log();
        bytes[8] = 0x00;
        let mut r = TlogReader::new(&bytes[..]);
        assert!(matches!(
            r.next(),
            Some(Err(TlogError::BadFrame { offset: 0, .. }))
        ));
        assert!(r.next().is_none());
    }
}
