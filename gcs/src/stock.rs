//! What the ground station sends a stock follower each tick, in the form its autopilot's
//! guided interface honours. The target is the same as a formation follower's (the predicted
//! leader state plus the offset, at the time the setpoint lands); only its encoding differs:
//!
//! - **ArduPilot Rover** (GUIDED): `SET_POSITION_TARGET_LOCAL_NED`, velocity only
//!   ([`ardupilot_rover::VELOCITY_TYPE_MASK`]). Rover's GUIDED takes a position target alone
//!   (the velocity is then ignored) and refuses a target whose acceleration is not ignored,
//!   so the ground station closes the position loop itself in ArduPilot's follow form
//!   (`AP_Follow`: desired velocity = target velocity + `FOLL_POS_P` x position error): the
//!   target's velocity plus [`ARDUPILOT_POS_P`] times the gap between the target and the
//!   follower's own position predicted to the same landing time from its latest telemetry,
//!   capped at [`ARDUPILOT_SPEED_CAP`]. Rover turns it into a heading and a speed.
//! - **PX4** (Offboard): `SET_POSITION_TARGET_GLOBAL_INT` about the scenario's `home`
//!   (`MAV_FRAME_GLOBAL_RELATIVE_ALT_INT`, altitude 0): position with velocity and
//!   acceleration feed-forward ([`px4::POS_VEL_ACC_TYPE_MASK`]); PX4 closes the loop. Latitude
//!   and longitude, not local NED: each real vehicle's EKF origin is its own.
//!
//! Neither autopilot reads a time of validity (ArduPilot takes the target on arrival, PX4
//! stamps it on arrival), so `time_boot_ms` carries the ground station's clock, the sender's
//! time as MAVLink defines the field. The delay is compensated by the prediction alone.

use nalgebra::{Vector2, Vector4};
use proto::autopilot::{ardupilot_rover, px4, Autopilot};
use proto::contract::VEHICLE_COMPONENT_ID;
use proto::dialect::{
    MavFrame, PositionTargetTypemask, SET_POSITION_TARGET_GLOBAL_INT_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use proto::rover::Home;
use proto::MavMessage;

/// Position gain of the ArduPilot follow form [1/s]: a position gap closes with a 2 s time
/// constant. ArduPilot's own `FOLL_POS_P` defaults to 0.1 (a 10 s time constant, made for a
/// vehicle that trails its leader at a distance and lets the gap breathe); a formation has to
/// hold its offsets, so the gap must close faster. The loop it closes has the follower's
/// speed and heading response and what is left of the link delay after the prediction in it
/// (the follower's own position is predicted to the landing time, so the link delay is not a
/// dead time of this loop); with a residual lag `tau` of up to 1 s the loop's phase loss at
/// its crossover is `POS_P x tau` = 0.5 rad, well inside the 1.57 rad (90 deg) that a
/// proportional loop around an integrator keeps stable with some margin. Higher gains chase
/// the telemetry's noise and make the heading weave at small gaps.
pub const ARDUPILOT_POS_P: f64 = 0.5;

/// Speed the ArduPilot velocity command is capped at [m/s]: Rover's `WP_SPEED` default (2 m/s),
/// the speed its GUIDED velocity targets are limited to unless the vehicle is configured
/// otherwise. A capped command keeps its direction.
pub const ARDUPILOT_SPEED_CAP: f64 = 2.0;

/// The largest acceleration feed-forward sent to PX4 [m/s^2]: a finite difference of two
/// predictions that jumped (a leader sample after a gap) is not an acceleration to follow.
pub const PX4_ACCEL_LIMIT: f64 = 2.0;

/// A follower's own state from its telemetry: the station-clock time the sample was taken at
/// (not when it arrived), position and velocity in the scenario frame (x north, y east).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OwnState {
    /// Station time of the sample [s].
    pub time: f64,
    /// Position [m].
    pub position: Vector2<f64>,
    /// Velocity [m/s].
    pub velocity: Vector2<f64>,
}

impl OwnState {
    /// Its position moved along its velocity to station time `at`.
    pub fn position_at(&self, at: f64) -> Vector2<f64> {
        self.position + self.velocity * (at - self.time)
    }
}

/// The ArduPilot follow-form velocity for `target` (position, velocity) landing at station time
/// `landing`, from the follower's `own` state (none yet: the target's velocity alone): the
/// target velocity plus [`ARDUPILOT_POS_P`] x (target position - own position at landing),
/// capped at [`ARDUPILOT_SPEED_CAP`].
pub fn ardupilot_velocity(
    target: Vector4<f64>,
    landing: f64,
    own: Option<&OwnState>,
) -> Vector2<f64> {
    let mut v = Vector2::new(target[2], target[3]);
    if let Some(own) = own {
        let gap = Vector2::new(target[0], target[1]) - own.position_at(landing);
        v += gap * ARDUPILOT_POS_P;
    }
    let speed = v.norm();
    if speed > ARDUPILOT_SPEED_CAP {
        v *= ARDUPILOT_SPEED_CAP / speed;
    }
    v
}

/// The velocity-only SET_POSITION_TARGET_LOCAL_NED ArduPilot Rover's GUIDED turns into a
/// heading and a speed.
pub fn ardupilot_setpoint(
    target_system: u8,
    time_boot_ms: u32,
    velocity: Vector2<f64>,
) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms,
        x: 0.0,
        y: 0.0,
        z: 0.0,
        vx: velocity[0] as f32,
        vy: velocity[1] as f32,
        vz: 0.0,
        afx: 0.0,
        afy: 0.0,
        afz: 0.0,
        yaw: 0.0,
        yaw_rate: 0.0,
        type_mask: PositionTargetTypemask::from_bits_retain(ardupilot_rover::VELOCITY_TYPE_MASK),
        target_system,
        target_component: VEHICLE_COMPONENT_ID,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
    })
}

/// The SET_POSITION_TARGET_GLOBAL_INT PX4's Offboard tracks: `target` (position about `home`,
/// velocity) and the acceleration feed-forward `accel`, altitude 0 relative to home.
pub fn px4_setpoint(
    target_system: u8,
    time_boot_ms: u32,
    home: &Home,
    target: Vector4<f64>,
    accel: Vector2<f64>,
) -> MavMessage {
    let (lat, lon) = home.to_geodetic(target[0], target[1]);
    // The *_INT frame number (6), deprecated in the dialect in favour of 3 but the one PX4's
    // receiver matches for this message.
    #[allow(deprecated)]
    let frame = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT;
    MavMessage::SET_POSITION_TARGET_GLOBAL_INT(SET_POSITION_TARGET_GLOBAL_INT_DATA {
        time_boot_ms,
        lat_int: (lat * 1e7).round() as i32,
        lon_int: (lon * 1e7).round() as i32,
        alt: 0.0,
        vx: target[2] as f32,
        vy: target[3] as f32,
        vz: 0.0,
        afx: accel[0] as f32,
        afy: accel[1] as f32,
        afz: 0.0,
        yaw: 0.0,
        yaw_rate: 0.0,
        type_mask: PositionTargetTypemask::from_bits_retain(px4::POS_VEL_ACC_TYPE_MASK),
        target_system,
        target_component: VEHICLE_COMPONENT_ID,
        coordinate_frame: frame,
    })
}

/// What a stock follower's encoder remembers between ticks: the last target velocity, for
/// PX4's acceleration feed-forward.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StockEncoder {
    last: Option<(f64, Vector2<f64>)>,
}

impl StockEncoder {
    /// The setpoint for a follower running `autopilot` (None for ours: they get
    /// [`proto::contract::TargetSetpoint`]), for `target` landing at station time `landing`,
    /// sent at station time `now`.
    #[allow(clippy::too_many_arguments)]
    pub fn encode(
        &mut self,
        autopilot: Autopilot,
        target_system: u8,
        now: f64,
        landing: f64,
        target: Vector4<f64>,
        own: Option<&OwnState>,
        home: &Home,
    ) -> Option<MavMessage> {
        let ms = (now * 1000.0).round().clamp(0.0, f64::from(u32::MAX)) as u32;
        match autopilot {
            Autopilot::Formation => None,
            Autopilot::ArdupilotRover => Some(ardupilot_setpoint(
                target_system,
                ms,
                ardupilot_velocity(target, landing, own),
            )),
            Autopilot::Px4 => {
                let v = Vector2::new(target[2], target[3]);
                let mut a = match self.last {
                    Some((t, last)) if landing > t => (v - last) / (landing - t),
                    _ => Vector2::zeros(),
                };
                if a.norm() > PX4_ACCEL_LIMIT {
                    a *= PX4_ACCEL_LIMIT / a.norm();
                }
                self.last = Some((landing, v));
                Some(px4_setpoint(target_system, ms, home, target, a))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ardupilot_gets_velocity_only_local_ned_with_the_follow_correction() {
        let mut enc = StockEncoder::default();
        let home = Home::SITL;
        // Target at (10, 0) moving north at 1 m/s, landing at t = 2.4; the follower was at
        // (7, 1) at t = 1.9 moving north at 1 m/s: at landing it is at (7.5, 1).
        let target = Vector4::new(10.0, 0.0, 1.0, 0.0);
        let own = OwnState {
            time: 1.9,
            position: Vector2::new(7.0, 1.0),
            velocity: Vector2::new(1.0, 0.0),
        };
        let m = enc
            .encode(
                Autopilot::ArdupilotRover,
                3,
                2.0,
                2.4,
                target,
                Some(&own),
                &home,
            )
            .unwrap();
        let MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) = m else {
            panic!("{m:?}")
        };
        assert_eq!(d.type_mask.bits(), 0x0DC7);
        assert_eq!(d.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED);
        assert_eq!(
            (d.target_system, d.target_component, d.time_boot_ms),
            (3, 1, 2000)
        );
        // 1 + 0.5 x 2.5 north, 0.5 x -1 east.
        assert!(
            (f64::from(d.vx) - 2.25 * 2.0 / 2.25f64.hypot(0.5)).abs() < 1e-5,
            "capped: {d:?}"
        );
        let v = ardupilot_velocity(Vector4::new(10.0, 0.0, 0.5, 0.0), 2.4, Some(&own));
        assert!(
            (v - Vector2::new(0.5 + 0.5 * 2.5, -0.5)).norm() < 1e-12,
            "{v}"
        );
        assert!((f64::from(d.vx).hypot(f64::from(d.vy)) - ARDUPILOT_SPEED_CAP).abs() < 1e-5);
        assert!(d.vy < 0.0, "the cap keeps the direction");
        // The acceleration and position fields are ignored by the mask, and zero.
        assert_eq!((d.x, d.y, d.afx, d.afy), (0.0, 0.0, 0.0, 0.0));
        // No telemetry yet: the target velocity alone.
        let v = ardupilot_velocity(target, 2.4, None);
        assert_eq!(v, Vector2::new(1.0, 0.0));
        // On the target at landing: no correction.
        let on = OwnState {
            position: Vector2::new(9.5, 0.0),
            ..own
        };
        assert!(
            (ardupilot_velocity(target, 2.4, Some(&on)) - Vector2::new(1.0, 0.0)).norm() < 1e-12
        );
    }

    #[test]
    fn px4_gets_global_int_position_velocity_and_acceleration_about_home() {
        let mut enc = StockEncoder::default();
        let home = Home::SITL;
        let at = |enc: &mut StockEncoder, landing: f64, target: Vector4<f64>| match enc.encode(
            Autopilot::Px4,
            4,
            landing - 0.4,
            landing,
            target,
            None,
            &home,
        ) {
            Some(MavMessage::SET_POSITION_TARGET_GLOBAL_INT(d)) => d,
            other => panic!("{other:?}"),
        };
        let d = at(&mut enc, 1.0, Vector4::new(100.0, 50.0, 1.0, 0.0));
        assert_eq!(d.type_mask.bits(), 0x0C00);
        assert_eq!(
            d.coordinate_frame as u8, 6,
            "MAV_FRAME_GLOBAL_RELATIVE_ALT_INT"
        );
        assert_eq!((d.target_system, d.target_component), (4, 1));
        let (lat, lon) = home.to_geodetic(100.0, 50.0);
        assert_eq!(
            (d.lat_int, d.lon_int),
            ((lat * 1e7).round() as i32, (lon * 1e7).round() as i32)
        );
        // 100 m north is about 0.0009 deg of latitude.
        assert!(((f64::from(d.lat_int) * 1e-7 - home.lat()) - 100.0 / 111_000.0).abs() < 2e-5);
        assert_eq!(
            (d.vx, d.vy, d.afx, d.afy),
            (1.0, 0.0, 0.0, 0.0),
            "no acceleration yet"
        );
        // 0.02 s later the velocity grew by 0.01 m/s: 0.5 m/s^2 north.
        let d = at(&mut enc, 1.02, Vector4::new(100.02, 50.0, 1.01, 0.0));
        assert!((f64::from(d.afx) - 0.5).abs() < 1e-4, "{d:?}");
        // A jump is limited.
        let d = at(&mut enc, 1.04, Vector4::new(100.04, 50.0, 3.0, 0.0));
        assert!((f64::from(d.afx) - PX4_ACCEL_LIMIT).abs() < 1e-4, "{d:?}");
        // Ours get no stock message.
        assert!(enc
            .encode(
                Autopilot::Formation,
                2,
                0.0,
                0.4,
                Vector4::zeros(),
                None,
                &home
            )
            .is_none());
    }
}
