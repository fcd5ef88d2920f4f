//! The ground station's receive path on arbitrary bytes: `FrameParser` -> signature check ->
//! decoding -> fleet bookkeeping (heartbeats, link state, TIMESYNC round trips, telemetry
//! assembly, restarts, stale samples) -> the formation tick in `poll` (leader estimate,
//! robust predictor, setpoints, metrics, trace), for the paper scenario (leader 1,
//! followers 2 and 3).
//!
//! Input layout: see `common.rs`. Flags bits 2-3 pick how often the station is polled:
//! after every 1, 2, 4 or 8 frames. Header byte 1 is the largest time step between two
//! frames, in ms (0 keeps the clock still). Nothing may panic.

#![no_main]

mod common;

use common::{for_each_frame, Header, Rng, BASE_UNIX_MICROS};
use station::ground::{GroundStation, StationConfig};
use station::{PredictorKind, Scenario};
use libfuzzer_sys::fuzz_target;
use std::sync::OnceLock;

fn scenario() -> &'static Scenario {
    static S: OnceLock<Scenario> = OnceLock::new();
    S.get_or_init(Scenario::paper)
}

fn unix_micros(now: f64) -> u64 {
    BASE_UNIX_MICROS + (now * 1e6) as u64
}

fuzz_target!(|data: &[u8]| {
    let Some((h, stream)) = Header::split(data) else {
        return;
    };
    let mut station =
        GroundStation::new(scenario(), PredictorKind::Robust, StationConfig::default());
    if let Some(v) = h.verifier() {
        station.set_verifier(v);
    }
    let poll_every = 1u32 << h.mode();
    let mut rng = Rng::new(h.seed);
    let mut now = 0.0f64;
    station.begin(now);
    let _ = station.poll(now);
    let mut frames = 0u32;
    for_each_frame(stream, &mut rng, |frame, rng| {
        now += rng.upto(h.scale as u32) as f64 * 1e-3;
        let _from_fleet = station.handle_frame(now, frame, unix_micros(now));
        frames += 1;
        if frames % poll_every == 0 {
            for out in station.poll(now) {
                // Whatever the station sends must be encodable and parse back.
                let bytes = proto::frame::encode_v2(&out.message, 255, 190, 0);
                assert!(proto::frame::RawFrame::parse(&bytes).is_ok());
            }
            let _ = station.take_events();
        }
    });
    // Let the clock run on so link loss, stale-leader handling and the end of the scenario
    // are reached on whatever state the frames left behind.
    for _ in 0..4 {
        now += 1.0;
        let _ = station.poll(now);
    }
    let _ = station.take_events();
    let _ = station.all_up();
    let _ = station.finished(now);
    let _ = station.summary();
    let _ = station.latest_formation_error(0);
    let _ = station.latest_formation_error(1);
    for v in station.vehicles().values() {
        let _ = v.drops.describe();
        let _ = v.drops.total();
    }
    let _ = station.unattributed.describe();
});
