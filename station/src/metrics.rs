//! The summary metrics of SCENARIO.md: prediction error `|zeta_o(t_k) - zeta_bar_o(t_k - r)|`
//! and formation error `|p_i - p_o - L_i|`, reduced to RMS and maximum over the configured
//! windows, and the per-sample trace of a run. The simulation world and the ground-station core
//! measure through the same [`Measure`], so both compute each error by one formula.

use crate::chatter::{worst, InputSummary, InputVariation};
use crate::config::MetricWindows;
use crate::separation::SeparationSummary;
use nalgebra::{Vector2, Vector4};
use serde::Serialize;
use std::io::{self, Write};
use std::path::Path;
use vehicle_sim::Input;

/// One follower at one sample.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FollowerRow {
    /// Its zeta `[x, y, vx, vy]`.
    pub zeta: Vector4<f64>,
    /// The target it tracks.
    pub target: Vector4<f64>,
    /// `|p_i - p_o - L_i|` [m].
    pub formation_error: f64,
}

/// One sample of a run.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TraceRow {
    /// Time [s].
    pub t: f64,
    /// The leader's zeta.
    pub leader: Vector4<f64>,
    /// The leader prediction that lands at t, `zeta_bar_o(t - r)`.
    pub prediction: Vector4<f64>,
    /// `|zeta_o(t) - zeta_bar_o(t - r)|`.
    pub prediction_error: f64,
    /// Followers in config order.
    pub followers: Vec<FollowerRow>,
    /// The smallest distance between any two vehicles at t, leader included [m] (NaN when
    /// fewer than two positions are known; [`crate::separation`]).
    pub separation: f64,
}

/// The time series of one run with one predictor.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Trace {
    /// Samples in time order.
    pub rows: Vec<TraceRow>,
}

/// The prediction error `|zeta_o(t) - zeta_bar_o(t - r)|`, all four components.
pub fn prediction_error(leader: &Vector4<f64>, arrived: &Vector4<f64>) -> f64 {
    (leader - arrived).norm()
}

/// The formation error `|p_i - p_o - L_i|` of a follower at `zeta` against the leader at
/// `leader` and its offset `offset` (positions only) [m].
pub fn formation_error(zeta: &Vector4<f64>, leader: &Vector4<f64>, offset: &Vector4<f64>) -> f64 {
    let p_o = Vector2::new(leader[0], leader[1]);
    (Vector2::new(zeta[0], zeta[1]) - p_o - Vector2::new(offset[0], offset[1])).norm()
}

/// Measures a run sample by sample: computes each error and feeds the summary windows.
#[derive(Debug, Clone)]
pub struct Measure {
    metrics: MetricsAccumulator,
    /// Each follower's input variation (the chattering measure, [`crate::chatter`]).
    inputs: Vec<InputVariation>,
}

impl Measure {
    /// Nothing measured yet.
    pub fn new(windows: MetricWindows) -> Self {
        Self {
            metrics: MetricsAccumulator::new(windows),
            inputs: Vec::new(),
        }
    }

    /// Follower `i`'s actuator input at `t`, for the chattering measure (samples before
    /// `metrics.from` are ignored, as by every metric).
    pub fn input(&mut self, i: usize, t: f64, u: Input) {
        if t < self.metrics.windows.from {
            return;
        }
        if self.inputs.len() <= i {
            self.inputs.resize(i + 1, InputVariation::default());
        }
        self.inputs[i].add(t, u);
    }

    /// Each follower's chattering measure so far, in follower order.
    pub fn inputs(&self) -> Vec<InputSummary> {
        self.inputs.iter().map(|v| v.summary()).collect()
    }

    /// The prediction error at `t` of the prediction `arrived` that lands then.
    pub fn prediction(&mut self, t: f64, leader: &Vector4<f64>, arrived: &Vector4<f64>) -> f64 {
        let e = prediction_error(leader, arrived);
        self.metrics.add_prediction(t, e);
        e
    }

    /// One follower's formation error at `t` (see [`formation_error`]).
    pub fn formation(
        &mut self,
        t: f64,
        zeta: &Vector4<f64>,
        leader: &Vector4<f64>,
        offset: &Vector4<f64>,
    ) -> f64 {
        let e = formation_error(zeta, leader, offset);
        self.metrics.add_formation(t, e);
        e
    }

    /// A closest pair found at `t` ([`MetricsAccumulator::add_separation`]).
    pub fn add_separation(&mut self, t: f64, a: usize, b: usize, d: f64, sysids: Option<[u8; 2]>) {
        self.metrics.add_separation(t, a, b, d, sysids);
    }

    /// The separation at `t` ([`MetricsAccumulator::separation`]).
    pub fn separation(
        &mut self,
        t: f64,
        points: &[Vector2<f64>],
        sysid: impl Fn(usize) -> u8,
    ) -> f64 {
        self.metrics.separation(t, points, sysid)
    }

    /// The reduced metrics so far.
    pub fn summary(&self) -> Summary {
        Summary {
            input: worst(&self.inputs()),
            ..self.metrics.summary()
        }
    }
}

/// The smallest formation error that means a follower is lost for good [m]: added to the
/// scenario's own extent in [`divergence_bound`].
pub const DIVERGED_FLOOR: f64 = 10.0;

/// The formation error beyond which a run has diverged [m]: what the scenario implies, three
/// times its extent (how far its reference takes the leader from its start, plus its largest
/// formation offset, plus the farthest follower's start from the leader's) plus
/// [`DIVERGED_FLOOR`]. A follower that stood still the whole run would stay under it; one past it
/// has run away. None for an external leader, whose path the scenario does not give.
pub fn divergence_bound(scenario: &crate::config::Scenario) -> Option<f64> {
    if scenario.external.is_some() {
        return None;
    }
    let end = scenario.steps as f64 * scenario.dt;
    let p0 = scenario.reference.at(0.0);
    let mut path = 0.0f64;
    let mut offset = 0.0f64;
    let n = (end.ceil() as usize).max(1);
    for k in 0..=n {
        let t = (k as f64).min(end);
        let p = scenario.reference.at(t);
        path = path.max((p[0] - p0[0]).hypot(p[1] - p0[1]));
        for f in &scenario.followers {
            let l = f.schedule.offset(t);
            offset = offset.max(l[0].hypot(l[1]));
        }
    }
    let z0 = scenario.leader_zeta0();
    let start = scenario
        .followers
        .iter()
        .map(|f| {
            let z = f.robot.vehicle.initial.zeta(f.robot.vehicle.plant.hand);
            (z[0] - z0[0]).hypot(z[1] - z0[1])
        })
        .fold(0.0, f64::max);
    let bound = DIVERGED_FLOOR + 3.0 * (path + offset + start);
    bound.is_finite().then_some(bound)
}

/// The reduced metrics of one run, with the keys SCENARIO.md defines.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Summary {
    /// RMS prediction error over `t >= from` [m, m/s mixed, as in Fig. 5 top].
    pub prediction_rms: f64,
    /// Maximum prediction error over `t >= from`.
    pub prediction_max: f64,
    /// RMS formation error over `t >= from`, followers pooled [m].
    pub formation_rms: f64,
    /// Maximum formation error over `t >= from` [m].
    pub formation_max: f64,
    /// RMS formation error over `from <= t < switch` [m].
    pub formation_rms_before_switch: f64,
    /// RMS formation error over `t >= after_switch_from` [m].
    pub formation_rms_after_switch: f64,
    /// The chattering measure of the followers' input over `t >= from`, the worst follower's
    /// of each number ([`crate::chatter`]).
    pub input: InputSummary,
    /// The smallest distance between any two vehicles, leader included, over every sample
    /// measured from t = 0 (not only the windows: a near miss at the start counts), when and
    /// between which ([`crate::separation`]).
    pub separation: SeparationSummary,
    /// What the ground station's safety checks did (`[safety]`, `[fence]`; zero on virtual
    /// time without the message path, where nothing checks them).
    pub safety: crate::safety::SafetyCounts,
}

#[derive(Debug, Clone, Copy, Default)]
struct Rms {
    sum_sq: f64,
    count: u64,
    max: f64,
}

impl Rms {
    fn add(&mut self, e: f64) {
        self.sum_sq += e * e;
        self.count += 1;
        self.max = self.max.max(e);
    }

    /// NaN when no sample fell in the window, so an empty window is never mistaken for zero.
    fn rms(&self) -> f64 {
        if self.count == 0 {
            f64::NAN
        } else {
            (self.sum_sq / self.count as f64).sqrt()
        }
    }

    fn max(&self) -> f64 {
        if self.count == 0 {
            f64::NAN
        } else {
            self.max
        }
    }
}

/// Accumulates samples into a [`Summary`].
#[derive(Debug, Clone)]
pub struct MetricsAccumulator {
    windows: MetricWindows,
    prediction: Rms,
    formation: Rms,
    before: Rms,
    after: Rms,
    separation: SeparationSummary,
}

impl MetricsAccumulator {
    /// An empty accumulator.
    pub fn new(windows: MetricWindows) -> Self {
        Self {
            windows,
            prediction: Rms::default(),
            formation: Rms::default(),
            before: Rms::default(),
            after: Rms::default(),
            separation: SeparationSummary::default(),
        }
    }

    /// A prediction-error sample at `t`.
    pub fn add_prediction(&mut self, t: f64, error: f64) {
        if t >= self.windows.from {
            self.prediction.add(error);
        }
    }

    /// A formation-error sample of one follower at `t`.
    pub fn add_formation(&mut self, t: f64, error: f64) {
        let w = &self.windows;
        if t < w.from {
            return;
        }
        self.formation.add(error);
        if t < w.switch {
            self.before.add(error);
        }
        if t >= w.after_switch_from {
            self.after.add(error);
        }
    }

    /// The reduced metrics.
    pub fn summary(&self) -> Summary {
        Summary {
            prediction_rms: self.prediction.rms(),
            prediction_max: self.prediction.max(),
            formation_rms: self.formation.rms(),
            formation_max: self.formation.max(),
            formation_rms_before_switch: self.before.rms(),
            formation_rms_after_switch: self.after.rms(),
            input: worst(&[]),
            separation: self.separation,
            safety: Default::default(),
        }
    }

    /// The separation at `t` of the vehicles at `points` (0 the leader, i follower i), the
    /// system ids of which `sysid` gives (0: none): the smallest distance, recorded in the
    /// summary whatever the windows; NaN when fewer than two are known.
    pub fn separation(
        &mut self,
        t: f64,
        points: &[Vector2<f64>],
        sysid: impl Fn(usize) -> u8,
    ) -> f64 {
        match crate::separation::closest_pair(points) {
            Some((a, b, d)) => {
                let ids = [sysid(a), sysid(b)];
                let ids = ids.iter().all(|&i| i != 0).then_some(ids);
                self.separation.add(t, a, b, d, ids);
                d
            }
            None => f64::NAN,
        }
    }

    /// A closest pair found at `t`: vehicles `a` and `b` (0 the leader, i follower i), `d`
    /// apart, with their system ids when known.
    pub fn add_separation(&mut self, t: f64, a: usize, b: usize, d: f64, sysids: Option<[u8; 2]>) {
        self.separation.add(t, a, b, d, sysids);
    }
}

/// Writes the CSV header for `followers` followers (see [`Trace::write_csv`]).
pub fn write_csv_header(out: &mut impl Write, followers: usize) -> io::Result<()> {
    let mut header = String::from(
        "t,leader_x,leader_y,leader_vx,leader_vy,pred_x,pred_y,pred_vx,pred_vy,prediction_error",
    );
    for i in 1..=followers {
        for col in [
            "x",
            "y",
            "vx",
            "vy",
            "target_x",
            "target_y",
            "formation_error",
        ] {
            header.push_str(&format!(",f{i}_{col}"));
        }
    }
    header.push_str(",separation");
    writeln!(out, "{header}")
}

impl TraceRow {
    /// `|eps(t)|` of the global formation error vector (eq. 20 stacked over followers).
    pub fn stacked_error(&self) -> f64 {
        self.followers
            .iter()
            .map(|f| f.formation_error.powi(2))
            .sum::<f64>()
            .sqrt()
    }

    /// Writes this sample as one CSV line (see [`Trace::write_csv`]).
    pub fn write_csv(&self, out: &mut impl Write) -> io::Result<()> {
        let (l, p) = (&self.leader, &self.prediction);
        write!(
            out,
            "{},{},{},{},{},{},{},{},{},{}",
            self.t, l[0], l[1], l[2], l[3], p[0], p[1], p[2], p[3], self.prediction_error
        )?;
        for f in &self.followers {
            let (z, g) = (&f.zeta, &f.target);
            write!(
                out,
                ",{},{},{},{},{},{},{}",
                z[0], z[1], z[2], z[3], g[0], g[1], f.formation_error
            )?;
        }
        writeln!(out, ",{}", self.separation)
    }
}

impl Trace {
    /// Writes the trace as CSV: one row per sample, `t` then the leader, the arrived
    /// prediction, the prediction error, then per follower i (1-based) its position, velocity,
    /// target position and formation error, then `separation`, the smallest distance between
    /// any two vehicles (NaN when unknown). Floats use the shortest text that reads back to the
    /// same value, so equal traces give equal bytes.
    pub fn write_csv(&self, out: &mut impl Write) -> io::Result<()> {
        let n = self.rows.first().map_or(0, |r| r.followers.len());
        write_csv_header(out, n)?;
        for r in &self.rows {
            r.write_csv(out)?;
        }
        Ok(())
    }

    /// Writes the CSV to `path`.
    pub fn save_csv(&self, path: &Path) -> io::Result<()> {
        let mut w = io::BufWriter::new(std::fs::File::create(path)?);
        self.write_csv(&mut w)?;
        w.flush()
    }

    /// `|eps(t)|` of the global formation error vector (eq. 20 stacked over followers), per
    /// sample, as Fig. 5 bottom plots it.
    pub fn global_formation_error(&self) -> Vec<(f64, f64)> {
        self.rows.iter().map(|r| (r.t, r.stacked_error())).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_select_the_right_samples() {
        let mut m = MetricsAccumulator::new(MetricWindows {
            from: 2.0,
            switch: 15.0,
            after_switch_from: 17.0,
        });
        m.add_formation(1.0, 100.0); // ignored
        m.add_formation(3.0, 3.0); // before
        m.add_formation(16.0, 4.0); // neither window but overall
        m.add_formation(20.0, 0.0); // after
        m.add_prediction(0.5, 9.0);
        m.add_prediction(2.0, 2.0);
        let s = m.summary();
        assert_eq!(s.formation_max, 4.0);
        assert!((s.formation_rms - (25.0f64 / 3.0).sqrt()).abs() < 1e-15);
        assert_eq!(s.formation_rms_before_switch, 3.0);
        assert_eq!(s.formation_rms_after_switch, 0.0);
        assert_eq!((s.prediction_rms, s.prediction_max), (2.0, 2.0));
    }

    #[test]
    fn empty_window_is_nan_not_zero() {
        let m = MetricsAccumulator::new(MetricWindows {
            from: 2.0,
            switch: 15.0,
            after_switch_from: 17.0,
        });
        assert!(m.summary().formation_rms.is_nan());
    }
}
