//! Writes the seed corpus of the fuzz targets into `fuzz/corpus/<target>/`: a handful of
//! inputs of valid traffic, plain and signed, with the header the targets expect (see
//! `fuzz_targets/common.rs`). Run from `fuzz/`: `cargo run --example corpus_gen`.
//! An optional argument names another output directory.

#[path = "../fuzz_targets/common.rs"]
mod common;

use common::{key, Header, BASE_UNIX_MICROS};
use proto::contract::{
    Heartbeat, TargetSetpoint, VehicleMode, VehicleTelemetry, GCS_COMPONENT_ID,
    VEHICLE_COMPONENT_ID,
};
use proto::dialect::TIMESYNC_DATA;
use proto::frame::FrameEncoder;
use proto::signing::{Framer, Signer};
use proto::MavMessage;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One sender per system id, plain or signed, stamping signatures at station time `t`.
struct Senders {
    signed: bool,
    framers: BTreeMap<u8, Framer>,
}

impl Senders {
    fn new(signed: bool) -> Self {
        Self {
            signed,
            framers: BTreeMap::new(),
        }
    }

    fn frame(&mut self, sysid: u8, msg: &MavMessage, t: f64) -> Vec<u8> {
        let signed = self.signed;
        let compid = if sysid >= 250 {
            GCS_COMPONENT_ID
        } else {
            VEHICLE_COMPONENT_ID
        };
        let framer = self
            .framers
            .entry(sysid)
            .or_insert_with(|| Framer::new(sysid, compid, signed.then(|| Signer::new(key(), 0))));
        framer.frame(msg, BASE_UNIX_MICROS + (t * 1e6) as u64)
    }
}

fn telemetry(t_ms: u32, p: [f64; 2], v: [f64; 2]) -> VehicleTelemetry {
    VehicleTelemetry {
        time_boot_ms: t_ms,
        position: p,
        velocity: v,
        heading: v[1].atan2(v[0]),
        turn_rate: 0.2,
        target_position: p,
        target_velocity: v,
        omega: [-0.04 * p[0], -0.04 * p[1]],
        sliding: [0.001, -0.002],
    }
}

/// A fleet talking to the ground station: heartbeats, TIMESYNC answers, `rounds` rounds of
/// telemetry from the leader (1) and the followers (2, 3), then a restart of vehicle 2,
/// another ground station's heartbeat and a stranger's.
fn fleet(s: &mut Senders, rounds: u32, noise: bool) -> Vec<u8> {
    let mut out = Vec::new();
    let mut t = 0.0;
    for id in 1..=3 {
        out.extend(s.frame(id, &Heartbeat::Vehicle(VehicleMode::Holding).encode(), t));
    }
    for k in 0..rounds {
        t = k as f64 * 0.02;
        let th = 0.2 * t;
        let leader = [th.cos() - 1.0, th.sin()];
        let lv = [-0.2 * th.sin(), 0.2 * th.cos()];
        for (id, off) in [(1u8, [0.0, 0.0]), (2, [-0.5, 0.5]), (3, [-0.5, -0.5])] {
            let p = [leader[0] + off[0], leader[1] + off[1]];
            for msg in telemetry(20 * k, p, lv).encode() {
                out.extend(s.frame(id, &msg, t));
            }
        }
        if noise && k % 2 == 1 {
            out.extend_from_slice(&[0x00, 0xFD, 0x07, 0xFE, 0x03, 0x55]);
        }
        if k == 1 {
            for id in 1..=3 {
                let answer = MavMessage::TIMESYNC(TIMESYNC_DATA {
                    tc1: 1_000_000 * id as i64,
                    ts1: 0,
                    ..Default::default()
                });
                out.extend(s.frame(id, &answer, t));
                out.extend(s.frame(id, &Heartbeat::Vehicle(VehicleMode::Tracking).encode(), t));
            }
        }
    }
    // Vehicle 2 restarts: its clock begins again at 0.
    for msg in telemetry(0, [-1.0, 1.0], [0.0, 0.0]).encode() {
        out.extend(s.frame(2, &msg, t));
    }
    out.extend(s.frame(254, &Heartbeat::Gcs.encode(), t));
    out.extend(s.frame(9, &Heartbeat::Vehicle(VehicleMode::Coasting).encode(), t));
    out
}

fn setpoint(ms: u32, target: u8, p: [f64; 2], v: [f64; 2]) -> MavMessage {
    TargetSetpoint {
        time_of_validity_ms: ms,
        target_system: target,
        position: p,
        velocity: v,
    }
    .encode()
}

/// A ground station talking to vehicle 2: setpoints along a line, a TIMESYNC request,
/// a setpoint for vehicle 3, one from another ground station, a heartbeat.
fn commands(s: &mut Senders, n: u32) -> Vec<u8> {
    let mut out = Vec::new();
    for k in 0..n {
        let t = k as f64 * 0.02;
        out.extend(s.frame(
            255,
            &setpoint(20 * k, 2, [-1.0 + 0.1 * t, 1.0], [0.1, 0.0]),
            t,
        ));
        if k == 3 {
            let req = MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1: 0,
                ts1: 123_456_789,
                ..Default::default()
            });
            out.extend(s.frame(255, &req, t));
            out.extend(s.frame(255, &Heartbeat::Gcs.encode(), t));
        }
    }
    let t = n as f64 * 0.02;
    out.extend(s.frame(255, &setpoint(20 * n, 3, [0.0, 0.0], [0.0, 0.0]), t));
    out.extend(s.frame(254, &setpoint(20 * n, 2, [5.0, 5.0], [0.0, 0.0]), t));
    out
}

/// Setpoints at the edges of what the decoder lets through: the largest and smallest finite
/// f32 values, positive and negative.
fn extreme_commands() -> Vec<u8> {
    let mut enc = FrameEncoder::new(255, GCS_COMPONENT_ID);
    let big = f32::MAX as f64;
    let tiny = f32::MIN_POSITIVE as f64;
    let mut out = Vec::new();
    for (k, (p, v)) in [
        ([0.0, 0.0], [0.0, 0.0]),
        ([big, -big], [0.0, 0.0]),
        ([0.0, 0.0], [big, big]),
        ([-big, big], [-big, big]),
        ([tiny, -tiny], [tiny, 1e30]),
    ]
    .into_iter()
    .enumerate()
    {
        out.extend(enc.encode(&setpoint(1000 * k as u32, 2, p, v)));
    }
    out
}

fn write(dir: &Path, target: &str, name: &str, header: Header, stream: &[u8]) {
    let d = dir.join(target);
    std::fs::create_dir_all(&d).expect("create corpus directory");
    let mut bytes = header.bytes().to_vec();
    bytes.extend_from_slice(stream);
    let path = d.join(name);
    std::fs::write(&path, &bytes).expect("write seed");
    println!("{} ({} bytes)", path.display(), bytes.len());
}

fn main() {
    let dir = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("corpus"));
    let h = |flags, scale, seed| Header { flags, scale, seed };

    // Ground station. Flags: bit 0 signing, bit 1 accept unsigned, bits 2-3 poll cadence.
    write(
        &dir,
        "gcs_receive",
        "fleet_plain",
        h(0x00, 20, 1),
        &fleet(&mut Senders::new(false), 6, false),
    );
    write(
        &dir,
        "gcs_receive",
        "fleet_signed",
        h(0x01, 20, 2),
        &fleet(&mut Senders::new(true), 6, false),
    );
    let mut mixed = fleet(&mut Senders::new(true), 3, true);
    mixed.extend(fleet(&mut Senders::new(false), 3, true));
    write(
        &dir,
        "gcs_receive",
        "fleet_mixed",
        h(0x03 | 0x04, 200, 3),
        &mixed,
    );

    // Vehicle. Flags: bit 0 signing, bit 1 accept unsigned, bit 2 answer TIMESYNC.
    write(
        &dir,
        "vehicle_receive",
        "setpoints_plain",
        h(0x04, 20, 4),
        &commands(&mut Senders::new(false), 20),
    );
    write(
        &dir,
        "vehicle_receive",
        "setpoints_signed",
        h(0x05, 20, 5),
        &commands(&mut Senders::new(true), 20),
    );
    write(
        &dir,
        "vehicle_receive",
        "setpoints_extreme",
        h(0x00, 200, 6),
        &extreme_commands(),
    );

    // Parser: both directions' traffic with noise in between.
    let mut both = fleet(&mut Senders::new(false), 2, true);
    both.extend(commands(&mut Senders::new(true), 4));
    write(&dir, "frame_parser", "mixed_traffic", h(0, 0, 7), &both);
}
