//! How many MAVLink messages per second the ground station can take in on one core: parse the
//! raw frame, decode it, hand it to the ground-station core (routing by system id, telemetry
//! assembly) and write it to a `.tlog`, as the networked shell does for every received frame.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use proto::contract::VehicleTelemetry;
use proto::frame::{FrameEncoder, FrameParser};
use proto::tlog::TlogWriter;
use station::ground::{GroundStation, StationConfig};
use station::{PredictorKind, Scenario};
use std::hint::black_box;

fn telemetry_frames(n: usize) -> Vec<u8> {
    let mut bytes = Vec::new();
    let mut encoders: Vec<FrameEncoder> = (1..=3).map(|id| FrameEncoder::new(id, 1)).collect();
    for k in 0..n {
        let t = k as f64 * 0.02;
        let tel = VehicleTelemetry {
            time_boot_ms: (k * 20) as u32,
            position: [t.sin(), t.cos()],
            velocity: [0.2, 0.1],
            heading: t,
            turn_rate: 0.2,
            target_position: [t.sin(), t.cos()],
            target_velocity: [0.2, 0.1],
            omega: [0.01, -0.02],
            sliding: [0.001, 0.002],
        };
        for enc in &mut encoders {
            for msg in tel.encode() {
                bytes.extend(enc.encode(&msg));
            }
        }
    }
    bytes
}

fn receive_path(c: &mut Criterion) {
    let samples = 500;
    let stream = telemetry_frames(samples);
    let frames = samples * 3 * 4;
    let scenario = Scenario::paper();
    let dir = std::env::temp_dir().join(format!("formation-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut group = c.benchmark_group("ground_station_receive");
    group.throughput(Throughput::Elements(frames as u64));
    group.bench_function("parse_decode_route_log", |b| {
        b.iter(|| {
            let mut station =
                GroundStation::new(&scenario, PredictorKind::Robust, StationConfig::default());
            let mut tlog = TlogWriter::create(dir.join("bench.tlog")).unwrap();
            let mut parser = FrameParser::new();
            parser.push(&stream);
            let mut now = 0.0;
            while let Some(frame) = parser.next_frame() {
                tlog.write(1_700_000_000_000_000, frame.bytes()).unwrap();
                if let Ok(msg) = frame.decode() {
                    now += 1e-5;
                    station.handle_message(now, frame.sysid(), &msg);
                }
            }
            tlog.flush().unwrap();
            black_box(station.vehicles().len())
        })
    });
    group.finish();
    let _ = std::fs::remove_dir_all(dir);
}

criterion_group!(benches, receive_path);
criterion_main!(benches);
