//! A measured, moving delay: the ground station measures each follower's one-way downlink
//! delay online and predicts the leader over that horizon, follower by follower
//! (`[link] delay = "measured"`; the constant `delay = r` stays the default and the paper's
//! case).
//!
//! # The estimator
//!
//! Assumption: the wall clocks of the ground station and of the vehicles are synchronised
//! (NTP, GPS time, or one machine), as the signing already assumes. Then the one-way delay is
//! a difference of two wall-clock times, with no symmetry assumed between the directions (the
//! paper's link delays the ground station's frames only):
//!
//! - each vehicle announces its own clock against its wall clock with its heartbeat, as a
//!   SYSTEM_TIME (`time_unix_usec`, `time_boot_ms`, taken at the same instant, so no delay is
//!   in it): the vehicle's boot on the wall clock, `W_v = time_unix_usec - time_boot_ms`;
//! - the ground station's TIMESYNC request carries its own time `ts1` and the vehicle's
//!   answer the vehicle's time `tc1` at which the request arrived; with `W_g` the station's
//!   start on the wall clock, the request took `d = (W_v + tc1) - (W_g + ts1)` to come down.
//!
//! One sample a second (the TIMESYNC period); the estimate is the median of the last
//! [`SAMPLES`], so one odd sample (a jittered or reordered request) moves nothing, and a step
//! of the delay is followed two samples after it (about 2 s). A sample is taken only if it is
//! finite and in [0, [`MAX_HORIZON`]] (clocks further apart than the delay show up as
//! negative samples, which are refused and counted). The horizon is the estimate on the
//! setpoint grid, at most [`MAX_HORIZON`]; before the first sample it is the scenario's
//! initial delay.
//!
//! # The prediction over a horizon that moves
//!
//! [`HorizonPredictor`] keeps the leader's states and held inputs per tick and evaluates the
//! predictors of [`crate::predictor`] for any horizon `n` ticks by direct quadrature
//! (O(n) per follower and tick): eq. (17) over the last n inputs, and eq. (19)'s correction
//! `zeta(t_k) - X_n(t_k - n dt)` with `X_n(t_{k-n})` the uncorrected prediction that was (or
//! would have been) made n ticks ago over the same horizon.

use crate::config::Scenario;
use crate::predictor::{extrapolate, PredictorKind};
use nalgebra::{Vector2, Vector4};
use std::collections::VecDeque;

/// Samples the delay estimate is the median of.
pub const SAMPLES: usize = 3;

/// Longest measured horizon [s].
pub const MAX_HORIZON: f64 = 10.0;

/// Refuses a scenario whose horizon is measured or whose link delay moves for the
/// simulation world (`gcs simulate` without `--network`), which has a constant delay line
/// only.
pub fn check_constant(scenario: &Scenario) -> anyhow::Result<()> {
    let moving = std::iter::once(&scenario.link)
        .chain(scenario.followers.iter().map(|f| &f.link))
        .any(|l| l.delay_profile_down.is_some() || l.delay_profile_up.is_some());
    if scenario.measured_delay || moving {
        anyhow::bail!(
            "scenario {}: a measured delay (`link.delay = \"measured\"`) or a delay profile \
             needs the message path: use `gcs simulate --network` or `gcs up`",
            scenario.name
        );
    }
    Ok(())
}

/// One vehicle's downlink delay, measured.
#[derive(Debug, Clone, Default)]
pub struct DelayMeter {
    /// The vehicle's boot on the wall clock [µs], from its SYSTEM_TIME.
    boot_unix_micros: Option<i64>,
    samples: VecDeque<f64>,
    /// Samples taken.
    pub taken: u64,
    /// Samples refused (negative, too long, or before the vehicle's clock was known).
    pub refused: u64,
    /// The latest sample [s].
    pub last: Option<f64>,
}

impl DelayMeter {
    /// The vehicle's SYSTEM_TIME: its wall clock and its own clock at one instant.
    pub fn on_vehicle_clock(&mut self, unix_micros: u64, boot_ms: u32) {
        self.boot_unix_micros = Some(unix_micros as i64 - i64::from(boot_ms) * 1000);
    }

    /// A TIMESYNC answer: `tc1` the vehicle's time the request arrived [ns on its clock],
    /// `ts1` the station's time it was sent [ns on the station's clock], and
    /// `station_boot_unix_micros` the station's start on the wall clock.
    pub fn on_timesync(&mut self, tc1_ns: i64, ts1_ns: i64, station_boot_unix_micros: f64) {
        let Some(vehicle_boot) = self.boot_unix_micros else {
            self.refused += 1;
            return;
        };
        let arrived = vehicle_boot as f64 + tc1_ns as f64 * 1e-3;
        let sent = station_boot_unix_micros + ts1_ns as f64 * 1e-3;
        let d = (arrived - sent) * 1e-6;
        if !(d.is_finite() && (0.0..=MAX_HORIZON).contains(&d)) {
            self.refused += 1;
            return;
        }
        self.taken += 1;
        self.last = Some(d);
        if self.samples.len() == SAMPLES {
            self.samples.pop_front();
        }
        self.samples.push_back(d);
    }

    /// The median of the last samples [s], if any.
    pub fn estimate(&self) -> Option<f64> {
        if self.samples.is_empty() {
            return None;
        }
        let mut v: Vec<f64> = self.samples.iter().copied().collect();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        Some(if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        })
    }
}

/// The leader predictions of [`crate::predictor`] over any horizon of whole ticks.
#[derive(Debug, Clone)]
pub struct HorizonPredictor {
    kind: PredictorKind,
    dt: f64,
    /// zeta at ticks k - len + 1 ..= k (newest last).
    zeta: VecDeque<Vector4<f64>>,
    /// The input held over [t_j, t_j+1) for j = k - len .. k - 1 (newest last).
    omega: VecDeque<Vector2<f64>>,
    zeta0: Vector4<f64>,
    capacity: usize,
}

impl HorizonPredictor {
    /// A predictor of `kind` on ticks of `dt`, for horizons up to `max_steps` ticks, for a
    /// leader at rest at `zeta0` with zero input before the first update.
    pub fn new(kind: PredictorKind, dt: f64, max_steps: usize, zeta0: Vector4<f64>) -> Self {
        Self {
            kind,
            dt,
            zeta: VecDeque::new(),
            omega: VecDeque::new(),
            zeta0,
            capacity: 2 * max_steps + 2,
        }
    }

    /// The longest horizon in ticks.
    pub fn max_steps(&self) -> usize {
        (self.capacity - 2) / 2
    }

    /// Tick k: the leader's `zeta(t_k)` and the input held over `[t_{k-1}, t_k)`.
    pub fn update(&mut self, zeta: Vector4<f64>, omega_prev: Vector2<f64>) {
        self.zeta.push_back(zeta);
        self.omega.push_back(omega_prev);
        if self.zeta.len() > self.capacity {
            self.zeta.pop_front();
            self.omega.pop_front();
        }
    }

    /// zeta `back` ticks before the newest (the rest state before the first).
    fn zeta_back(&self, back: usize) -> Vector4<f64> {
        let n = self.zeta.len();
        if back < n {
            self.zeta[n - 1 - back]
        } else {
            self.zeta0
        }
    }

    /// The input held over `[t_{k-back-1}, t_{k-back})`.
    fn omega_back(&self, back: usize) -> Vector2<f64> {
        let n = self.omega.len();
        if back < n {
            self.omega[n - 1 - back]
        } else {
            Vector2::zeros()
        }
    }

    /// The uncorrected prediction made `back` ticks ago over `n` ticks.
    fn base(&self, back: usize, n: usize) -> Vector4<f64> {
        let z = self.zeta_back(back);
        let h = n as f64 * self.dt;
        let mut acc = extrapolate(&z, h);
        if matches!(self.kind, PredictorKind::Standard | PredictorKind::Robust) {
            // eq. (17): the input held over [t_j, t_j + dt), j = m - age, weighs dt^2
            // (age - 1/2) in position and dt in velocity.
            let dt2 = self.dt * self.dt;
            for age in 1..=n {
                let w = self.omega_back(back + age - 1);
                let wp = dt2 * (age as f64 - 0.5);
                acc[0] += w.x * wp;
                acc[1] += w.y * wp;
                acc[2] += w.x * self.dt;
                acc[3] += w.y * self.dt;
            }
        }
        acc
    }

    /// The prediction of `zeta(t_k + n dt)` at the newest tick k (`n` at most
    /// [`HorizonPredictor::max_steps`]).
    pub fn predict(&self, n: usize) -> Vector4<f64> {
        let n = n.min(self.max_steps());
        match self.kind {
            PredictorKind::None => self.zeta_back(0),
            PredictorKind::Kinematic | PredictorKind::Standard => self.base(0, n),
            PredictorKind::Robust | PredictorKind::RobustKinematic => {
                self.base(0, n) + self.zeta_back(0) - self.base(n, n)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::predictor::Predictor;

    #[test]
    fn over_a_fixed_horizon_it_is_the_sliding_sum_predictor() {
        let zeta0 = Vector4::new(0.0, 0.0, 0.0, 0.0);
        let n = 20;
        for kind in PredictorKind::ALL {
            let mut fixed = Predictor::new(kind, 0.02, n, zeta0);
            let mut var = HorizonPredictor::new(kind, 0.02, 50, zeta0);
            let mut worst = 0.0_f64;
            for k in 0..300 {
                let t = k as f64 * 0.02;
                let zeta = Vector4::new(t.sin(), 1.0 - t.cos(), t.cos(), t.sin());
                let omega = Vector2::new((0.7 * t).cos(), -(0.3 * t).sin());
                let a = fixed.update(zeta, omega);
                var.update(zeta, omega);
                worst = worst.max((a - var.predict(n)).amax());
            }
            assert!(worst < 1e-9, "{kind}: {worst}");
        }
    }

    #[test]
    fn the_meter_takes_the_median_of_wall_clock_differences() {
        let mut m = DelayMeter::default();
        // Before the vehicle's clock is known, nothing can be measured.
        m.on_timesync(1_000_000_000, 0, 0.0);
        assert_eq!((m.estimate(), m.refused), (None, 1));
        // The vehicle booted 3 s after the station (wall clock 1e9 µs vs 1e9 + 3e6).
        let station_boot = 1e9;
        m.on_vehicle_clock(1_000_000_000 + 3_000_000 + 500_000, 500);
        // Sent at station 10 s, arrived at vehicle 7.4 s = station 10.4 s: 0.4 s down.
        m.on_timesync(7_400_000_000, 10_000_000_000, station_boot);
        assert!((m.estimate().unwrap() - 0.4).abs() < 1e-9);
        m.on_timesync(8_800_000_000, 11_000_000_000, station_boot);
        m.on_timesync(9_800_000_000, 12_000_000_000, station_boot);
        // Samples 0.4, 0.8, 0.8: the median follows the step at the second.
        assert!((m.estimate().unwrap() - 0.8).abs() < 1e-9);
        // A sample from clocks far apart (negative) is refused.
        m.on_timesync(0, 12_000_000_000, station_boot);
        assert_eq!(m.refused, 2);
    }
}

/// The ground station's side of a measured delay: a meter per follower, the predictor over
/// any horizon, and the predictions in flight to the first follower (for the prediction
/// error, measured when each lands).
#[derive(Debug, Clone)]
pub struct MeasuredHorizons {
    meters: std::collections::BTreeMap<u8, DelayMeter>,
    predictor: HorizonPredictor,
    period: f64,
    initial: f64,
    station_boot_unix_micros: f64,
    in_flight: VecDeque<(f64, Vector4<f64>)>,
    landed: Option<Vector4<f64>>,
}

impl MeasuredHorizons {
    /// For `scenario`'s followers, predicting with `kind` on ticks of `period`.
    pub fn new(scenario: &Scenario, kind: PredictorKind, period: f64) -> Self {
        let max_steps = (MAX_HORIZON / period).round() as usize;
        Self {
            meters: scenario
                .followers
                .iter()
                .map(|f| (f.robot.system_id, DelayMeter::default()))
                .collect(),
            predictor: HorizonPredictor::new(kind, period, max_steps, scenario.leader_zeta0()),
            period,
            initial: scenario.delay,
            station_boot_unix_micros: 0.0,
            in_flight: VecDeque::new(),
            landed: None,
        }
    }

    /// The station's clock `now` [s] read at wall-clock time `unix_micros`.
    pub fn note_wall(&mut self, now: f64, unix_micros: u64) {
        self.station_boot_unix_micros = unix_micros as f64 - now * 1e6;
    }

    /// A message from `sysid`: its clock (SYSTEM_TIME) or a TIMESYNC answer.
    pub fn on_message(&mut self, sysid: u8, msg: &proto::MavMessage) {
        use proto::MavMessage;
        let Some(m) = self.meters.get_mut(&sysid) else {
            return;
        };
        match msg {
            MavMessage::SYSTEM_TIME(d) => m.on_vehicle_clock(d.time_unix_usec, d.time_boot_ms),
            MavMessage::TIMESYNC(d) if d.tc1 != 0 => {
                m.on_timesync(d.tc1, d.ts1, self.station_boot_unix_micros)
            }
            _ => {}
        }
    }

    /// Tick k of the scenario: the leader's state and the input held over the last tick.
    pub fn update(&mut self, zeta: Vector4<f64>, omega_prev: Vector2<f64>) {
        self.predictor.update(zeta, omega_prev);
    }

    /// Follower `sysid`'s horizon [s]: its measured delay on the tick grid.
    pub fn horizon(&self, sysid: u8) -> f64 {
        let d = self
            .meters
            .get(&sysid)
            .and_then(DelayMeter::estimate)
            .unwrap_or(self.initial);
        self.steps(d) as f64 * self.period
    }

    fn steps(&self, d: f64) -> usize {
        ((d / self.period).round() as usize).min(self.predictor.max_steps())
    }

    /// The leader's predicted state `horizon` seconds after the newest tick.
    pub fn predict(&self, horizon: f64) -> Vector4<f64> {
        self.predictor.predict(self.steps(horizon))
    }

    /// The prediction sent to the first follower, valid at `valid` [station s].
    pub fn sent(&mut self, valid: f64, prediction: Vector4<f64>) {
        self.in_flight.push_back((valid, prediction));
    }

    /// The newest prediction valid at or before `now`, if one was sent yet.
    pub fn landed(&mut self, now: f64) -> Option<Vector4<f64>> {
        while let Some(&(valid, p)) = self.in_flight.front() {
            if valid > now + 1e-9 {
                break;
            }
            self.landed = Some(p);
            self.in_flight.pop_front();
        }
        self.landed
    }

    /// Each follower's meter by system id.
    pub fn meters(&self) -> &std::collections::BTreeMap<u8, DelayMeter> {
        &self.meters
    }
}

impl MeasuredHorizons {
    /// What `vehicles.json` shows under `measured_delay`: per follower system id, its horizon
    /// [s], the latest sample [s], and how many samples were taken and refused.
    pub fn report(&self) -> serde_json::Value {
        self.meters
            .iter()
            .map(|(id, m)| {
                (
                    id.to_string(),
                    serde_json::json!({
                        "horizon": self.horizon(*id),
                        "last_sample": m.last,
                        "samples": m.taken,
                        "refused": m.refused,
                    }),
                )
            })
            .collect::<serde_json::Map<_, _>>()
            .into()
    }
}
