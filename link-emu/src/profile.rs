//! Delay profiles: a one-way delay that moves with time, for one direction of a link.
//!
//! Written as one string (the `--delay-profile-down` / `--delay-profile-up` flags and the
//! `delay-profile-down` / `delay-profile-up` keys of a link table):
//!
//! | form | delay at time t (seconds since the link started) |
//! |---|---|
//! | `0.4` | constant 0.4 s |
//! | `step:0=0.4,10=0.8` | the value of the last point at or before t (0.4 until 10 s, then 0.8) |
//! | `ramp:0=0.4,10=0.4,20=0.8` | linear between the points, held before the first and after the last |
//! | `sine:MEAN,AMPLITUDE,PERIOD[,PHASE]` | `MEAN + AMPLITUDE sin(2 pi t / PERIOD + PHASE)`; `AMPLITUDE <= MEAN` |
//! | `file:PATH` | a file of `t delay` lines (spaces or a comma between; `#` starts a comment), linear as `ramp` |
//!
//! Every delay must be finite, >= 0 and at most [`MAX_DELAY`] s; point times finite, >= 0
//! and strictly increasing. A bad file is refused with its path and line.
//!
//! A frame takes the delay of the moment it enters the line; a line keeps order, so when the
//! delay drops, frames queue behind those sent before (as a real link's buffer does).

use std::path::Path;

/// Longest delay a profile may give [s].
pub const MAX_DELAY: f64 = 60.0;

/// Most points a profile may have.
pub const MAX_POINTS: usize = 1_000_000;

/// A delay that moves with time.
#[derive(Debug, Clone, PartialEq)]
pub enum DelayProfile {
    /// Always this delay [s].
    Constant(f64),
    /// Piecewise constant: each point's delay from its time on.
    Steps(Vec<(f64, f64)>),
    /// Piecewise linear between the points.
    Ramp(Vec<(f64, f64)>),
    /// `mean + amplitude sin(2 pi t / period + phase)`.
    Sine {
        /// Mean delay [s].
        mean: f64,
        /// Amplitude [s], at most the mean.
        amplitude: f64,
        /// Period [s], > 0.
        period: f64,
        /// Phase [rad].
        phase: f64,
    },
}

/// Why a profile is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProfileError {
    /// The text is not one of the forms.
    #[error("`{0}` is not a delay profile (allowed: SECONDS, step:T=D,..., ramp:T=D,..., sine:MEAN,AMPLITUDE,PERIOD[,PHASE], file:PATH)")]
    Form(String),
    /// A bad value in the text.
    #[error("{0}")]
    Value(String),
    /// A bad line in a profile file.
    #[error("{path}:{line}: {message}")]
    File {
        /// The file.
        path: String,
        /// 1-based line number (0: the file as a whole).
        line: usize,
        /// What is wrong.
        message: String,
    },
}

fn number(s: &str, what: &str) -> Result<f64, String> {
    s.trim()
        .parse::<f64>()
        .map_err(|_| format!("{what} `{}` is not a number", s.trim()))
}

fn check_delay(d: f64) -> Result<f64, String> {
    if d.is_finite() && (0.0..=MAX_DELAY).contains(&d) {
        Ok(d)
    } else {
        Err(format!(
            "a delay must be a finite number of seconds in [0, {MAX_DELAY}], got {d}"
        ))
    }
}

/// Checks one point after `prev` (the previous point's time).
fn check_point(t: f64, d: f64, prev: Option<f64>) -> Result<(f64, f64), String> {
    if !(t.is_finite() && t >= 0.0) {
        return Err(format!(
            "a time must be a finite number of seconds >= 0, got {t}"
        ));
    }
    if let Some(p) = prev {
        if t <= p {
            return Err(format!(
                "times must be strictly increasing, got {t} after {p}"
            ));
        }
    }
    Ok((t, check_delay(d)?))
}

fn points(list: &str) -> Result<Vec<(f64, f64)>, String> {
    let mut out: Vec<(f64, f64)> = Vec::new();
    for item in list.split(',') {
        let (t, d) = item
            .split_once('=')
            .ok_or_else(|| format!("a point is `TIME=DELAY`, got `{}`", item.trim()))?;
        let p = check_point(
            number(t, "time")?,
            number(d, "delay")?,
            out.last().map(|p| p.0),
        )?;
        out.push(p);
    }
    Ok(out)
}

impl DelayProfile {
    /// Parses and checks a profile; `file:` profiles are read from disk.
    pub fn parse(text: &str) -> Result<Self, ProfileError> {
        let text = text.trim();
        let value = |r: Result<Self, String>| r.map_err(ProfileError::Value);
        if let Some(list) = text.strip_prefix("step:") {
            return value(points(list).map(DelayProfile::Steps));
        }
        if let Some(list) = text.strip_prefix("ramp:") {
            return value(points(list).map(DelayProfile::Ramp));
        }
        if let Some(args) = text.strip_prefix("sine:") {
            return value(Self::sine(args));
        }
        if let Some(path) = text.strip_prefix("file:") {
            return Self::load(Path::new(path));
        }
        match text.parse::<f64>() {
            Ok(d) => value(check_delay(d).map(DelayProfile::Constant)),
            Err(_) => Err(ProfileError::Form(text.to_string())),
        }
    }

    fn sine(args: &str) -> Result<Self, String> {
        let v: Vec<&str> = args.split(',').collect();
        if !(3..=4).contains(&v.len()) {
            return Err(format!(
                "sine takes MEAN,AMPLITUDE,PERIOD[,PHASE], got {} values",
                v.len()
            ));
        }
        let mean = check_delay(number(v[0], "mean")?)?;
        let amplitude = number(v[1], "amplitude")?;
        let period = number(v[2], "period")?;
        let phase = v.get(3).map_or(Ok(0.0), |p| number(p, "phase"))?;
        if !(amplitude.is_finite() && amplitude >= 0.0 && amplitude <= mean) {
            return Err(format!(
                "the amplitude must be in [0, mean = {mean}] (a delay is never negative), got {amplitude}"
            ));
        }
        check_delay(mean + amplitude)?;
        if !(period.is_finite() && period > 0.0) {
            return Err(format!(
                "the period must be a finite number > 0 s, got {period}"
            ));
        }
        if !phase.is_finite() {
            return Err(format!("the phase must be finite, got {phase}"));
        }
        Ok(DelayProfile::Sine {
            mean,
            amplitude,
            period,
            phase,
        })
    }

    /// Reads a file of `t delay` lines (linear between them).
    pub fn load(path: &Path) -> Result<Self, ProfileError> {
        let err = |line: usize, message: String| ProfileError::File {
            path: path.display().to_string(),
            line,
            message,
        };
        let text = std::fs::read_to_string(path).map_err(|e| err(0, e.to_string()))?;
        let mut out: Vec<(f64, f64)> = Vec::new();
        for (i, raw) in text.lines().enumerate() {
            let line = raw.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let fields: Vec<&str> = line
                .split(|c: char| c == ',' || c.is_whitespace())
                .filter(|f| !f.is_empty())
                .collect();
            if fields.len() != 2 {
                return Err(err(i + 1, format!("expected `TIME DELAY`, got `{line}`")));
            }
            if out.len() >= MAX_POINTS {
                return Err(err(i + 1, format!("at most {MAX_POINTS} points")));
            }
            let p = number(fields[0], "time")
                .and_then(|t| Ok((t, number(fields[1], "delay")?)))
                .and_then(|(t, d)| check_point(t, d, out.last().map(|p| p.0)))
                .map_err(|m| err(i + 1, m))?;
            out.push(p);
        }
        if out.is_empty() {
            return Err(err(
                0,
                "no points: write one `TIME DELAY` line per point".into(),
            ));
        }
        Ok(DelayProfile::Ramp(out))
    }

    /// The delay at `t` [s since the link started].
    pub fn at(&self, t: f64) -> f64 {
        match self {
            DelayProfile::Constant(d) => *d,
            DelayProfile::Steps(p) => {
                let i = p.partition_point(|(pt, _)| *pt <= t);
                p[i.saturating_sub(1)].1
            }
            DelayProfile::Ramp(p) => {
                let i = p.partition_point(|(pt, _)| *pt <= t);
                if i == 0 {
                    return p[0].1;
                }
                if i == p.len() {
                    return p[i - 1].1;
                }
                let ((t0, d0), (t1, d1)) = (p[i - 1], p[i]);
                d0 + (d1 - d0) * (t - t0) / (t1 - t0)
            }
            DelayProfile::Sine {
                mean,
                amplitude,
                period,
                phase,
            } => (mean + amplitude * (std::f64::consts::TAU * t / period + phase).sin()).max(0.0),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn forms_give_their_delays() {
        let p = DelayProfile::parse("step:0=0.4,10=0.8").unwrap();
        assert_eq!(
            (p.at(0.0), p.at(9.999), p.at(10.0), p.at(99.0)),
            (0.4, 0.4, 0.8, 0.8)
        );
        let p = DelayProfile::parse("ramp:0=0.4,10=0.4,20=0.8").unwrap();
        assert!((p.at(15.0) - 0.6).abs() < 1e-12);
        assert_eq!((p.at(5.0), p.at(30.0)), (0.4, 0.8));
        let p = DelayProfile::parse("sine:0.6,0.2,10").unwrap();
        assert!((p.at(2.5) - 0.8).abs() < 1e-12);
        assert_eq!(
            DelayProfile::parse(" 0.3 ").unwrap(),
            DelayProfile::Constant(0.3)
        );
    }

    #[test]
    fn bad_profiles_say_what_is_wrong() {
        let e = |s: &str| DelayProfile::parse(s).unwrap_err().to_string();
        assert!(
            e("step:0=0.4,10=-0.8").contains("[0, 60]"),
            "{}",
            e("step:0=0.4,10=-0.8")
        );
        assert!(e("ramp:0=0.4,10=inf").contains("finite"));
        assert!(e("ramp:0=NaN").contains("finite"));
        assert!(e("step:10=0.4,5=0.8").contains("strictly increasing"));
        assert!(e("step:0=0.4,0=0.8").contains("strictly increasing"));
        assert!(e("sine:0.2,0.3,10").contains("amplitude"));
        assert!(e("sine:0.2,0.1,0").contains("period"));
        assert!(e("wobble").contains("allowed"));
        assert!(e("-0.1").contains("[0, 60]"));
    }

    #[test]
    fn a_bad_file_is_refused_with_its_line() {
        let dir = std::env::temp_dir().join(format!("profile-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let cases = [
            ("# t delay\n0 0.4\n10, 0.8\n", None),
            ("0 0.4\n\n10 -0.8\n", Some((3, "[0, 60]"))),
            ("0 0.4\n10 nan\n", Some((2, "finite"))),
            ("0 0.4\n10 0.8\n5 0.6\n", Some((3, "strictly increasing"))),
            ("0 0.4 7\n", Some((1, "TIME DELAY"))),
            ("# nothing\n", Some((0, "no points"))),
        ];
        for (i, (text, want)) in cases.iter().enumerate() {
            let path = dir.join(format!("p{i}.txt"));
            std::fs::write(&path, text).unwrap();
            let got = DelayProfile::parse(&format!("file:{}", path.display()));
            match want {
                None => assert!((got.unwrap().at(5.0) - 0.6).abs() < 1e-12),
                Some((line, msg)) => {
                    let e = got.unwrap_err().to_string();
                    let at = format!("{}:{line}:", path.display());
                    assert!(e.contains(&at) && e.contains(msg), "{e}");
                }
            }
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
