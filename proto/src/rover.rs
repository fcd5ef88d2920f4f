//! What standard MAVLink tools (QGroundControl, MAVProxy, MAVSDK) need to show a formation
//! vehicle as a rover on a map: its position about a geodetic [`Home`], and the common-dialect
//! messages a simulated autopilot publishes (GLOBAL_POSITION_INT, GPS_RAW_INT, VFR_HUD,
//! SYS_STATUS, HOME_POSITION, AUTOPILOT_VERSION, MESSAGE_INTERVAL). Pure encoders: the vehicle
//! (`vehicle_sim::streams`) decides when each is sent and passes the state in.
//!
//! The local frame is the contract's (`proto::contract`): x north, y east, z 0, about the home.
//! Local NED -> latitude/longitude is done on the WGS84 ellipsoid by the `map_3d` crate
//! (docs/protocol.md says why that one).

use std::fmt;

use mavlink::dialects::common::{
    GpsFixType, MavMessage, MavProtocolCapability, MavSysStatusSensor, MavSysStatusSensorExtended,
    AUTOPILOT_VERSION_DATA, GLOBAL_POSITION_INT_DATA, GPS_RAW_INT_DATA, HOME_POSITION_DATA,
    MESSAGE_INTERVAL_DATA, SYS_STATUS_DATA, VFR_HUD_DATA,
};

/// Altitudes a home may have [m above mean sea level]: from below the Dead Sea shore to above
/// Everest, with margin.
pub const HOME_ALT_RANGE: (f64, f64) = (-1000.0, 10000.0);

/// Where the local frame's origin is on Earth: WGS84 latitude and longitude [deg] and altitude
/// [m above mean sea level]. Checked on construction: latitude in [-90, 90], longitude in
/// [-180, 180], altitude finite and in [`HOME_ALT_RANGE`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Home {
    lat: f64,
    lon: f64,
    alt: f64,
}

/// Why a home was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HomeError {
    /// Latitude not a number in [-90, 90] degrees.
    #[error("latitude {0} is not in [-90, 90] degrees")]
    Latitude(f64),
    /// Longitude not a number in [-180, 180] degrees.
    #[error("longitude {0} is not in [-180, 180] degrees")]
    Longitude(f64),
    /// Altitude not finite or outside [`HOME_ALT_RANGE`].
    #[error("altitude {0} is not in [-1000, 10000] m above mean sea level")]
    Altitude(f64),
    /// Not `LAT,LON` or `LAT,LON,ALT` with numbers.
    #[error("expected LAT,LON or LAT,LON,ALT in degrees and metres, got {0:?}")]
    Format(String),
}

impl Home {
    /// ArduPilot SITL's default home (CMAC, Canberra): -35.363261, 149.165230, 584 m, so tools
    /// behave as they do with SITL.
    pub const SITL: Home = Home {
        lat: -35.363261,
        lon: 149.165230,
        alt: 584.0,
    };

    /// A checked home: `lat`, `lon` [deg], `alt` [m AMSL].
    pub fn new(lat: f64, lon: f64, alt: f64) -> Result<Self, HomeError> {
        if !(-90.0..=90.0).contains(&lat) {
            return Err(HomeError::Latitude(lat));
        }
        if !(-180.0..=180.0).contains(&lon) {
            return Err(HomeError::Longitude(lon));
        }
        if !(HOME_ALT_RANGE.0..=HOME_ALT_RANGE.1).contains(&alt) {
            return Err(HomeError::Altitude(alt));
        }
        Ok(Self { lat, lon, alt })
    }

    /// From `[lat, lon]` (altitude that of [`Home::SITL`]) or `[lat, lon, alt]`, as config files
    /// write it.
    pub fn from_slice(v: &[f64]) -> Result<Self, HomeError> {
        match *v {
            [lat, lon] => Self::new(lat, lon, Self::SITL.alt),
            [lat, lon, alt] => Self::new(lat, lon, alt),
            _ => Err(HomeError::Format(format!("{v:?}"))),
        }
    }

    /// Latitude [deg].
    pub fn lat(&self) -> f64 {
        self.lat
    }

    /// Longitude [deg].
    pub fn lon(&self) -> f64 {
        self.lon
    }

    /// Altitude [m above mean sea level].
    pub fn alt(&self) -> f64 {
        self.alt
    }

    /// Latitude and longitude [deg] of the local point `north`, `east` [m] (on the home's
    /// altitude), on WGS84.
    pub fn to_geodetic(&self, north: f64, east: f64) -> (f64, f64) {
        let (lat, lon, _alt) = map_3d::ned2geodetic(
            north,
            east,
            0.0,
            self.lat.to_radians(),
            self.lon.to_radians(),
            self.alt,
            map_3d::Ellipsoid::WGS84,
        );
        (lat.to_degrees(), lon.to_degrees())
    }

    /// The local point (north, east) [m] of latitude and longitude `lat`, `lon` [deg] on the
    /// home's altitude, on WGS84: the inverse of [`Home::to_geodetic`].
    pub fn to_local(&self, lat: f64, lon: f64) -> (f64, f64) {
        let (north, east, _down) = map_3d::geodetic2ned(
            lat.to_radians(),
            lon.to_radians(),
            self.alt,
            self.lat.to_radians(),
            self.lon.to_radians(),
            self.alt,
            map_3d::Ellipsoid::WGS84,
        );
        (north, east)
    }
}

impl Default for Home {
    fn default() -> Self {
        Self::SITL
    }
}

/// `LAT,LON,ALT`, which [`str::parse`] reads back.
impl fmt::Display for Home {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{},{},{}", self.lat, self.lon, self.alt)
    }
}

/// `LAT,LON` or `LAT,LON,ALT` (degrees, metres), as `vehicle-sim --home` takes it.
impl std::str::FromStr for Home {
    type Err = HomeError;

    fn from_str(s: &str) -> Result<Self, HomeError> {
        let nums: Result<Vec<f64>, _> = s.split(',').map(|p| p.trim().parse::<f64>()).collect();
        match nums {
            Ok(v) if v.len() == 2 || v.len() == 3 => Self::from_slice(&v),
            _ => Err(HomeError::Format(s.to_string())),
        }
    }
}

/// The state a map needs, sampled at one instant of the vehicle's clock.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Kinematics {
    /// Vehicle time [ms since boot].
    pub time_boot_ms: u32,
    /// Hand-point position (x north, y east) [m], as LOCAL_POSITION_NED reports it.
    pub position: [f64; 2],
    /// Hand-point velocity [m/s].
    pub velocity: [f64; 2],
    /// Heading [rad] from north toward east.
    pub heading: f64,
}

/// How a vehicle's estimator reports its motion against the truth: what a firmware's
/// navigation filter shows a ground station besides the position itself.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimator {
    /// Its heading this far clockwise of the truth [rad].
    pub heading_offset: f64,
    /// The direction of its velocity this far clockwise of the truth [rad].
    pub velocity_offset: f64,
    /// Its velocity's magnitude over the true one.
    pub speed_scale: f64,
}

impl Estimator {
    /// An estimator that reports the truth.
    pub const EXACT: Estimator = Estimator {
        heading_offset: 0.0,
        velocity_offset: 0.0,
        speed_scale: 1.0,
    };
}

impl Kinematics {
    /// As reported by `estimator`: the heading turned by its heading offset (within
    /// [-pi, pi), [`wrap_pi`]), the velocity turned by its velocity offset and scaled by its
    /// speed scale, the position as it is.
    pub fn estimated(self, estimator: &Estimator) -> Self {
        let (s, c) = estimator.velocity_offset.sin_cos();
        let k = estimator.speed_scale;
        let [vn, ve] = self.velocity;
        Self {
            velocity: [k * (c * vn - s * ve), k * (s * vn + c * ve)],
            heading: wrap_pi(self.heading + estimator.heading_offset),
            ..self
        }
    }

    /// Ground speed [m/s].
    pub fn ground_speed(&self) -> f64 {
        self.velocity[0].hypot(self.velocity[1])
    }
}

/// Degrees as MAVLink's degE7 integers.
fn deg_e7(deg: f64) -> i32 {
    (deg * 1e7).round() as i32
}

/// `text` as STATUSTEXT: one message for up to 50 bytes; a longer text in 50-byte chunks
/// sharing the non-zero `id`, numbered by `chunk_seq`, the last one shorter than the field (a
/// NUL ends it), as ArduPilot sends them.
pub fn statustext(
    severity: mavlink::dialects::common::MavSeverity,
    text: &str,
    id: u16,
) -> Vec<MavMessage> {
    use mavlink::dialects::common::STATUSTEXT_DATA;
    let bytes = text.as_bytes();
    if bytes.len() <= 50 {
        return vec![MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: text.into(),
            id: 0,
            chunk_seq: 0,
        })];
    }
    let mut chunks: Vec<&[u8]> = bytes.chunks(50).collect();
    if bytes.len().is_multiple_of(50) {
        chunks.push(&[]);
    }
    chunks
        .into_iter()
        .enumerate()
        .map(|(seq, chunk)| {
            let mut field = [0u8; 50];
            field[..chunk.len()].copy_from_slice(chunk);
            MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity,
                text: field.into(),
                id: id.max(1),
                chunk_seq: seq as u8,
            })
        })
        .collect()
}

/// `a` [rad] in [-pi, pi); 0 where not finite.
pub fn wrap_pi(a: f64) -> f64 {
    let r = (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
    if r.is_finite() {
        r
    } else {
        0.0
    }
}

/// An angle [rad] as centidegrees in 0..=35999 (0 north, clockwise).
pub fn centidegrees(rad: f64) -> u16 {
    let cd = (rad.to_degrees().rem_euclid(360.0) * 100.0).round() as u32;
    (cd % 36000) as u16
}

/// m/s as cm/s, saturated to i16.
fn cm_s(v: f64) -> i16 {
    (v * 100.0).round().clamp(i16::MIN as f64, i16::MAX as f64) as i16
}

/// GLOBAL_POSITION_INT: lat/lon [degE7] of the local position about `home`, `alt` the home's
/// [mm AMSL], `relative_alt` 0 (a ground vehicle), `vx`/`vy` [cm/s] north/east, `vz` 0, `hdg`
/// the heading [cdeg, 0..35999].
pub fn global_position_int(home: &Home, k: &Kinematics) -> MavMessage {
    let (lat, lon) = home.to_geodetic(k.position[0], k.position[1]);
    MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
        time_boot_ms: k.time_boot_ms,
        lat: deg_e7(lat),
        lon: deg_e7(lon),
        alt: (home.alt * 1000.0).round() as i32,
        vx: cm_s(k.velocity[0]),
        vy: cm_s(k.velocity[1]),
        hdg: centidegrees(k.heading),
        ..Default::default()
    })
}

/// Horizontal position uncertainty SITL's simulated GPS reports (HDOP 1.21, ×100).
pub const GPS_EPH: u16 = 121;
/// Vertical position uncertainty SITL's simulated GPS reports (VDOP 2.00, ×100).
pub const GPS_EPV: u16 = 200;
/// Satellites a simulated GPS sees.
pub const GPS_SATELLITES: u8 = 10;

/// GPS_RAW_INT of a simulated GPS with a 3D fix: `time_usec` the vehicle time [µs since boot],
/// position as [`global_position_int`], `vel` ground speed [cm/s], `cog` the direction of the
/// velocity [cdeg] (the heading when standing still), eph/epv and satellites as SITL. The
/// extensions: `alt_ellipsoid` the home's altitude (no geoid is modelled), accuracies 0 (the
/// simulated position is exact), `yaw` 0 (a GPS without heading).
pub fn gps_raw_int(home: &Home, k: &Kinematics) -> MavMessage {
    let (lat, lon) = home.to_geodetic(k.position[0], k.position[1]);
    let speed = k.ground_speed();
    let vel = (speed * 100.0).round().min(u16::MAX as f64 - 1.0) as u16;
    let course = if vel > 0 {
        k.velocity[1].atan2(k.velocity[0])
    } else {
        k.heading
    };
    MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
        time_usec: k.time_boot_ms as u64 * 1000,
        lat: deg_e7(lat),
        lon: deg_e7(lon),
        alt: (home.alt * 1000.0).round() as i32,
        eph: GPS_EPH,
        epv: GPS_EPV,
        vel,
        cog: centidegrees(course),
        fix_type: GpsFixType::GPS_FIX_TYPE_3D_FIX,
        satellites_visible: GPS_SATELLITES,
        alt_ellipsoid: (home.alt * 1000.0).round() as i32,
        ..Default::default()
    })
}

/// VFR_HUD: `groundspeed` [m/s] (and `airspeed`, which a rover without an airspeed sensor
/// reports as its ground speed), `heading` [deg, 0..359], `throttle` 0, `alt` the home's [m],
/// `climb` 0.
pub fn vfr_hud(home: &Home, k: &Kinematics) -> MavMessage {
    let speed = k.ground_speed() as f32;
    MavMessage::VFR_HUD(VFR_HUD_DATA {
        airspeed: speed,
        groundspeed: speed,
        alt: home.alt as f32,
        heading: (centidegrees(k.heading) / 100) as i16,
        ..Default::default()
    })
}

/// The subsystems a simulated rover has, all present, enabled and healthy.
pub fn rover_sensors() -> MavSysStatusSensor {
    MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_GYRO
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_ACCEL
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_MAG
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_GPS
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_YAW_POSITION
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        | MavSysStatusSensor::MAV_SYS_STATUS_AHRS
}

/// SYS_STATUS: [`rover_sensors`] present, enabled and healthy; load 0; no battery monitor
/// (voltage UINT16_MAX, current -1, remaining -1, as the message defines "unknown"); no
/// communication errors counted here (the vehicle's drop counters are in its STATS line).
pub fn sys_status() -> MavMessage {
    MavMessage::SYS_STATUS(SYS_STATUS_DATA {
        onboard_control_sensors_present: rover_sensors(),
        onboard_control_sensors_enabled: rover_sensors(),
        onboard_control_sensors_health: rover_sensors(),
        voltage_battery: u16::MAX,
        current_battery: -1,
        battery_remaining: -1,
        // Spelt out: a flags field defaults to its first flag, not to none.
        onboard_control_sensors_present_extended: MavSysStatusSensorExtended::empty(),
        onboard_control_sensors_enabled_extended: MavSysStatusSensorExtended::empty(),
        onboard_control_sensors_health_extended: MavSysStatusSensorExtended::empty(),
        ..Default::default()
    })
}

/// HOME_POSITION: the home [degE7, mm AMSL], at the local origin (x, y, z 0), identity
/// orientation, no approach vector, stamped `time_usec` [µs since boot].
pub fn home_position(home: &Home, time_usec: u64) -> MavMessage {
    MavMessage::HOME_POSITION(HOME_POSITION_DATA {
        latitude: deg_e7(home.lat),
        longitude: deg_e7(home.lon),
        altitude: (home.alt * 1000.0).round() as i32,
        q: [1.0, 0.0, 0.0, 0.0],
        time_usec,
        ..Default::default()
    })
}

/// What the vehicle's MAVLink implementation can do: MAVLink 2, COMMAND_INT, float parameters
/// (every parameter is MAV_PARAM_TYPE_REAL32; PARAM_FLOAT is deprecated but what older tools
/// look for, PARAM_ENCODE_C_CAST what newer ones do, and for REAL32 the two encodings are the
/// same bytes), SET_POSITION_TARGET_LOCAL_NED setpoints.
#[allow(deprecated)]
pub fn capabilities() -> MavProtocolCapability {
    MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
}

/// FIRMWARE_VERSION_TYPE of a development release (the crate's major version is 0).
const FIRMWARE_VERSION_TYPE_DEV: u32 = 0;
/// FIRMWARE_VERSION_TYPE_OFFICIAL.
const FIRMWARE_VERSION_TYPE_OFFICIAL: u32 = 255;

/// The crate version `major.minor.patch` as MAVLink packs a software version: one byte each,
/// then the release type (development while the major version is 0, official after).
pub fn software_version(version: &str) -> u32 {
    let mut parts = version
        .split(['.', '-', '+'])
        .map(|p| p.parse::<u32>().unwrap_or(0).min(255));
    let mut next = || parts.next().unwrap_or(0);
    let (major, minor, patch) = (next(), next(), next());
    let kind = if major == 0 {
        FIRMWARE_VERSION_TYPE_DEV
    } else {
        FIRMWARE_VERSION_TYPE_OFFICIAL
    };
    major << 24 | minor << 16 | patch << 8 | kind
}

/// High bytes of every vehicle's uid: "FORM", so uids of formation vehicles do not collide with
/// small integers other software uses.
pub const UID_PREFIX: u64 = 0x464F_524D_0000_0000;

/// AUTOPILOT_VERSION: [`capabilities`], flight software version from this crate's version
/// ([`software_version`]), `uid` [`UID_PREFIX`] | system id, vendor/product 0.
pub fn autopilot_version(system_id: u8) -> MavMessage {
    MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
        capabilities: capabilities(),
        uid: UID_PREFIX | system_id as u64,
        flight_sw_version: software_version(env!("CARGO_PKG_VERSION")),
        ..Default::default()
    })
}

/// MESSAGE_INTERVAL for `message_id`: `interval_us` > 0 the interval [µs], -1 disabled, 0 not
/// available (as the message defines).
pub fn message_interval(message_id: u32, interval_us: i32) -> MavMessage {
    MavMessage::MESSAGE_INTERVAL(MESSAGE_INTERVAL_DATA {
        interval_us,
        message_id: message_id.min(u16::MAX as u32) as u16,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// WGS84 semi-major axis [m] and flattening, for the independent check below.
    const A: f64 = 6_378_137.0;
    const F: f64 = 1.0 / 298.257_223_563;

    /// Radii of curvature at latitude `lat` [rad] and height `h` [m] above the ellipsoid:
    /// meridional M + h and prime vertical N + h (a metre at 584 m up spans a smaller angle
    /// than on the ellipsoid, by 584 / 6.4e6 = 9e-5).
    fn radii(lat: f64, h: f64) -> (f64, f64) {
        let e2 = F * (2.0 - F);
        let w = (1.0 - e2 * lat.sin().powi(2)).sqrt();
        (A * (1.0 - e2) / w.powi(3) + h, A / w + h)
    }

    /// Distance [m] between two nearby points by the haversine formula on the sphere that
    /// osculates the ellipsoid along the line joining them (Euler's radius of curvature in
    /// that azimuth): independent of map_3d's ECEF round trip.
    fn haversine(lat1: f64, lon1: f64, lat2: f64, lon2: f64, h: f64) -> f64 {
        let (p1, p2) = (lat1.to_radians(), lat2.to_radians());
        let (dp, dl) = (p2 - p1, (lon2 - lon1).to_radians());
        let (m, n) = radii((p1 + p2) / 2.0, h);
        // Azimuth on the local plane, then the radius of curvature in that azimuth.
        let az = (dl * n * p1.cos()).atan2(dp * m);
        let r = 1.0 / (az.cos().powi(2) / m + az.sin().powi(2) / n);
        let h = (dp / 2.0).sin().powi(2) + p1.cos() * p2.cos() * (dl / 2.0).sin().powi(2);
        2.0 * r * h.sqrt().asin()
    }

    fn decode_lat_lon(msg: &MavMessage) -> (f64, f64) {
        match msg {
            MavMessage::GLOBAL_POSITION_INT(d) => (d.lat as f64 * 1e-7, d.lon as f64 * 1e-7),
            MavMessage::GPS_RAW_INT(d) => (d.lat as f64 * 1e-7, d.lon as f64 * 1e-7),
            other => panic!("no position in {other:?}"),
        }
    }

    #[test]
    fn known_offsets_land_within_a_decimetre() {
        let home = Home::SITL;
        for (n, e) in [
            (100.0, 0.0),
            (0.0, 100.0),
            (-30.0, 40.0),
            (700.0, -2400.0),
            (0.0, 0.0),
        ] {
            let k = Kinematics {
                position: [n, e],
                ..Kinematics::default()
            };
            let (lat, lon) = decode_lat_lon(&global_position_int(&home, &k));
            let d = haversine(home.lat(), home.lon(), lat, lon, home.alt());
            let want = f64::hypot(n, e);
            assert!((d - want).abs() < 0.1, "({n}, {e}): {d} m, want {want} m");
            // North is north, east is east.
            for (offset, moved) in [(n, lat - home.lat()), (e, lon - home.lon())] {
                if offset == 0.0 {
                    assert!(moved.abs() < 1e-7, "({n}, {e}) moved {moved} deg");
                } else {
                    assert_eq!(moved.signum(), offset.signum(), "({n}, {e})");
                }
            }
            assert_eq!(decode_lat_lon(&gps_raw_int(&home, &k)), (lat, lon));
        }
    }

    #[test]
    fn an_estimators_heading_offset_turns_heading_and_velocity_not_position() {
        let k = Kinematics {
            time_boot_ms: 7,
            position: [1.0, 2.0],
            velocity: [1.0, 0.0],
            heading: 3.13,
        };
        let turned = Estimator {
            heading_offset: 0.025,
            velocity_offset: 0.025,
            speed_scale: 1.0,
        };
        let e = k.estimated(&turned);
        assert_eq!((e.time_boot_ms, e.position), (7, [1.0, 2.0]));
        // Clockwise: a northward velocity gains an eastward part.
        assert!((e.velocity[0] - 0.025f64.cos()).abs() < 1e-12);
        assert!((e.velocity[1] - 0.025f64.sin()).abs() < 1e-12);
        assert!((e.ground_speed() - 1.0).abs() < 1e-12);
        // Within [-pi, pi): 3.155 rad is -3.128.
        assert!(
            (e.heading - (3.155 - std::f64::consts::TAU)).abs() < 1e-12,
            "{}",
            e.heading
        );
        assert_eq!(k.estimated(&Estimator::EXACT).velocity, k.velocity);
        // A slow estimator: the same direction, a shorter velocity.
        let slow = Estimator {
            speed_scale: 0.99,
            ..Estimator::EXACT
        };
        let e = k.estimated(&slow);
        assert_eq!((e.heading, e.position), (k.heading, k.position));
        assert!((e.ground_speed() - 0.99).abs() < 1e-12);
        // The heading alone turned: the velocity as it is.
        let heading_only = Estimator {
            heading_offset: -0.2,
            ..Estimator::EXACT
        };
        let e = k.estimated(&heading_only);
        assert_eq!(e.velocity, k.velocity);
        assert!((e.heading - 2.93).abs() < 1e-12, "{}", e.heading);
    }

    #[test]
    fn to_local_inverts_to_geodetic_to_a_millimetre() {
        for home in [Home::SITL, Home::new(47.397742, 8.545594, 488.0).unwrap()] {
            for (n, e) in [(0.0, 0.0), (1.5, -2.25), (-300.0, 1200.0), (2500.0, 40.0)] {
                let (lat, lon) = home.to_geodetic(n, e);
                let (n2, e2) = home.to_local(lat, lon);
                assert!(
                    (n2 - n).abs() < 1e-3 && (e2 - e).abs() < 1e-3,
                    "({n}, {e}): ({n2}, {e2})"
                );
            }
        }
    }

    #[test]
    fn a_metre_north_is_the_meridian_arc() {
        // 1 m north at the SITL home is 1 / M radians of latitude.
        let home = Home::SITL;
        let (m, _) = radii(home.lat().to_radians(), home.alt());
        let (lat, lon) = home.to_geodetic(1000.0, 0.0);
        let want = home.lat() + (1000.0 / m).to_degrees();
        assert!(
            (lat - want).to_radians().abs() * m < 0.01,
            "{lat} vs {want}"
        );
        assert!((lon - home.lon()).abs() < 1e-12);
    }

    #[test]
    fn global_position_fields_have_their_units() {
        let home = Home::new(10.0, 20.0, 12.5).unwrap();
        let k = Kinematics {
            time_boot_ms: 1234,
            position: [0.0, 0.0],
            velocity: [0.5, -0.25],
            heading: -std::f64::consts::FRAC_PI_2,
        };
        let MavMessage::GLOBAL_POSITION_INT(d) = global_position_int(&home, &k) else {
            panic!()
        };
        assert_eq!(
            (d.time_boot_ms, d.lat, d.lon, d.alt, d.relative_alt),
            (1234, 100_000_000, 200_000_000, 12_500, 0)
        );
        assert_eq!((d.vx, d.vy, d.vz, d.hdg), (50, -25, 0, 27_000));
        let MavMessage::VFR_HUD(h) = vfr_hud(&home, &k) else {
            panic!()
        };
        assert_eq!((h.heading, h.throttle), (270, 0));
        assert!((h.groundspeed - 0.559_017).abs() < 1e-5);
        let MavMessage::GPS_RAW_INT(g) = gps_raw_int(&home, &k) else {
            panic!()
        };
        assert_eq!(
            (g.time_usec, g.vel, g.fix_type),
            (1_234_000, 56, GpsFixType::GPS_FIX_TYPE_3D_FIX)
        );
        // Course of (0.5 north, -0.25 east): 360 - 26.57 degrees.
        assert_eq!(g.cog, 33_343);
        assert_eq!((g.eph, g.epv, g.satellites_visible), (121, 200, 10));
    }

    #[test]
    fn headings_wrap_into_0_to_35999() {
        assert_eq!(centidegrees(0.0), 0);
        assert_eq!(centidegrees(std::f64::consts::TAU), 0);
        assert_eq!(centidegrees(-1e-9), 0);
        assert_eq!(centidegrees(7.0 * std::f64::consts::PI), 18_000);
        assert_eq!(centidegrees(359.996f64.to_radians()), 0);
        assert_eq!(centidegrees(359.99f64.to_radians()), 35_999);
    }

    #[test]
    fn homes_are_checked_and_print_back() {
        assert_eq!(Home::default(), Home::SITL);
        assert_eq!("-35.363261,149.16523,584".parse(), Ok(Home::SITL));
        assert_eq!("-35.363261, 149.16523".parse(), Ok(Home::SITL));
        let h: Home = "45.5,-73.25,-12".parse().unwrap();
        assert_eq!(h.to_string().parse(), Ok(h));
        assert_eq!("91,0".parse::<Home>(), Err(HomeError::Latitude(91.0)));
        assert_eq!("0,180.5".parse::<Home>(), Err(HomeError::Longitude(180.5)));
        assert!(matches!(
            "0,0,inf".parse::<Home>(),
            Err(HomeError::Altitude(_))
        ));
        assert!(matches!(
            "NaN,0".parse::<Home>(),
            Err(HomeError::Latitude(_))
        ));
        assert!(matches!(
            "0,0,1e5".parse::<Home>(),
            Err(HomeError::Altitude(_))
        ));
        for bad in ["", "1", "1,2,3,4", "a,b", "1,,2"] {
            assert!(
                matches!(bad.parse::<Home>(), Err(HomeError::Format(_))),
                "{bad}"
            );
        }
        assert!(matches!(
            Home::from_slice(&[1.0]),
            Err(HomeError::Format(_))
        ));
    }

    #[test]
    fn home_position_and_autopilot_version() {
        let MavMessage::HOME_POSITION(h) = home_position(&Home::SITL, 5000) else {
            panic!()
        };
        assert_eq!(
            (h.latitude, h.longitude, h.altitude),
            (-353_632_610, 1_491_652_300, 584_000)
        );
        assert_eq!((h.q, h.time_usec), ([1.0, 0.0, 0.0, 0.0], 5000));
        let MavMessage::AUTOPILOT_VERSION(v) = autopilot_version(7) else {
            panic!()
        };
        assert_eq!(v.uid, UID_PREFIX | 7);
        assert!(v.capabilities.contains(
            MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        ));
        assert_eq!(software_version("0.1.0"), 0x0001_0000);
        assert_eq!(software_version("2.3.4"), 0x0203_04FF);
        assert_eq!(software_version("1.2.3-rc1"), 0x0102_03FF);
    }

    #[test]
    fn sys_status_reports_no_battery() {
        let MavMessage::SYS_STATUS(s) = sys_status() else {
            panic!()
        };
        assert_eq!(
            (s.voltage_battery, s.current_battery, s.battery_remaining),
            (u16::MAX, -1, -1)
        );
        assert_eq!(
            s.onboard_control_sensors_health,
            s.onboard_control_sensors_present
        );
        assert!(s
            .onboard_control_sensors_present
            .contains(MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_GPS));
    }
}
