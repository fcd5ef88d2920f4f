//! A vehicle's receive path on arbitrary bytes: `FrameParser` -> `VehicleInbox` (signature
//! check, sender and addressee, setpoint validation) -> `VehicleRuntime` (setpoint
//! selection, coasting and holding, super-twisting control, RK4 plant) -> telemetry, for the
//! paper scenario's follower 1 (system id 2, obeying ground station 255).
//!
//! Input layout: see `common.rs`. Header byte 1 is the largest number of 1 ms steps run after
//! each frame. Flags bits 2-3: with bit 2 set, every TIMESYNC request is answered and the
//! answer checked. The vehicle's state must stay finite on every step, whatever setpoints
//! get in (they are finite f32 values, but may be as large as f32::MAX).

#![no_main]

mod common;

use common::{for_each_frame, Header, Rng, BASE_UNIX_MICROS};
use libfuzzer_sys::fuzz_target;
use proto::contract::timesync_reply;
use proto::frame::{encode_v2, RawFrame};
use std::sync::OnceLock;
use vehicle_sim::inbox::{Command, VehicleInbox};
use vehicle_sim::{RuntimeConfig, VehicleConfig, VehicleRuntime};

const OWN_ID: u8 = 2;
const GCS_ID: u8 = 255;
/// Steps per input at most (10 s of vehicle time), to keep the fuzzer fast.
const STEP_BUDGET: u32 = 10_000;
/// Steps after the last frame, once a setpoint got in: past the default hold timeout (1 s),
/// so coasting and then holding on the last setpoint are reached.
const TAIL_STEPS: u32 = 1_100;

fn robot() -> &'static VehicleConfig {
    static R: OnceLock<VehicleConfig> = OnceLock::new();
    R.get_or_init(|| vehicle_sim::paper_robot(1).expect("paper robot 1 exists"))
}

fn unix_micros(t: f64) -> u64 {
    BASE_UNIX_MICROS + (t * 1e6) as u64
}

fn step_checked(rt: &mut VehicleRuntime, last: &Option<proto::contract::TargetSetpoint>) {
    rt.step();
    assert!(
        rt.vehicle().state().is_finite(),
        "state {:?} not finite at t = {} after setpoint {:?}",
        rt.vehicle().state(),
        rt.time(),
        last
    );
    if let Some(tel) = rt.telemetry() {
        let vals = [
            tel.position,
            tel.velocity,
            tel.target_position,
            tel.target_velocity,
            tel.omega,
            tel.sliding,
            [tel.heading, tel.turn_rate],
        ];
        assert!(
            vals.iter().flatten().all(|v| v.is_finite()),
            "telemetry {tel:?} not finite after setpoint {last:?}"
        );
        for msg in tel.encode() {
            assert!(RawFrame::parse(&encode_v2(&msg, OWN_ID, 1, 0)).is_ok());
        }
    }
}

fuzz_target!(|data: &[u8]| {
    let Some((h, stream)) = Header::split(data) else {
        return;
    };
    let mut inbox = VehicleInbox::new(OWN_ID, GCS_ID, h.verifier());
    let mut rt = VehicleRuntime::new(robot(), RuntimeConfig::default());
    let answer_timesync = h.mode() & 1 != 0;
    let mut rng = Rng::new(h.seed);
    let mut budget = STEP_BUDGET;
    let mut last = None;
    for_each_frame(stream, &mut rng, |frame, rng| {
        match inbox.accept(frame, unix_micros(rt.time())) {
            Some(Command::Setpoint(sp)) => {
                let now = rt.time();
                let _ = rt.on_setpoint(now, sp);
                last = Some(sp);
            }
            Some(Command::Timesync(msg)) => {
                if answer_timesync {
                    let now_ns = (rt.time() * 1e9) as i64;
                    if let Some(reply) = timesync_reply(&msg, now_ns) {
                        assert!(RawFrame::parse(&encode_v2(&reply, OWN_ID, 1, 0)).is_ok());
                    }
                }
            }
            // Other authentic frames (heartbeats) and everything dropped move nothing.
            _ => {}
        }
        let n = rng.upto(h.scale as u32).min(budget);
        budget -= n;
        for _ in 0..n {
            step_checked(&mut rt, &last);
        }
    });
    if last.is_some() {
        for _ in 0..TAIL_STEPS {
            step_checked(&mut rt, &last);
        }
    }
    let _ = rt.mode();
    let _ = inbox.drops;
});
