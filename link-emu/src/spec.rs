//! One vocabulary for the link emulator's options, on the command line and in
//! files. [`LinkSpec`] is what a scenario file says about a link, with keys
//! spelt exactly as `link-emu`'s flags without the leading dashes
//! (`loss-down = 10` is `--loss-down 10`); [`LinkSpec::resolve`] checks it
//! into the delays, seed and per-direction [`FaultConfig`]s that the
//! [`relay`](crate::relay) or a virtual-time simulation runs, and
//! [`LinkSpec::to_args`] turns it back into flags for a program that spawns
//! `link-emu`.
//!
//! The value parsers here (`parse_percent`, `parse_seconds`,
//! `parse_gilbert_elliott`, `parse_outage`) are the ones the binary's flags
//! use, so a value means the same and is refused with the same message
//! wherever it is written. Pure: no I/O.

use std::time::Duration;

use serde::Deserialize;

use crate::link::{Direction, FaultConfig, GilbertElliott, Outage};
#[cfg(feature = "relay")]
use crate::relay::RelayConfig;
#[cfg(feature = "relay")]
use proto::address::Endpoint;

/// Why one option value is unusable. The messages read well after
/// `invalid value 'X' for '--flag <VALUE>':`, as clap prints them, and after
/// a field name, as [`SpecError`] prints them.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ValueError {
    /// The text is not a number.
    #[error("'{0}' is not a number")]
    NotANumber(String),
    /// A probability outside 0..=100 (or NaN).
    #[error("must be a percentage in 0..=100, got {0}")]
    Percent(f64),
    /// A time that is negative, infinite or NaN.
    #[error("must be a number of seconds >= 0, got {0}")]
    Seconds(f64),
    /// A time too long for a [`Duration`].
    #[error(transparent)]
    TooLong(#[from] std::time::TryFromFloatSecsError),
    /// A Gilbert-Elliott model without 2 to 4 values.
    #[error("expected p,r[,1-h[,1-k]] (2 to 4 percentages in 0..=100), got {0} values")]
    GilbertElliottArity(usize),
    /// One value of a Gilbert-Elliott model is unusable.
    #[error("{name} {error}")]
    GilbertElliottValue {
        /// Which one: `p`, `r`, `1-h` or `1-k`.
        name: &'static str,
        /// What is wrong with it.
        error: Box<ValueError>,
    },
    /// A time window not written `T1-T2`.
    #[error("expected T1-T2 in seconds, e.g. 5.0-7.0, got '{0}'")]
    WindowForm(String),
    /// A time window that does not start before it ends.
    #[error("T1 must be before T2, got {start}-{end}")]
    WindowOrder {
        /// T1 [s].
        start: f64,
        /// T2 [s].
        end: f64,
    },
    /// A delay profile that is refused ([`crate::profile`]).
    #[error(transparent)]
    Profile(#[from] crate::profile::ProfileError),
}

/// A number as the command line writes it (surrounding blanks allowed).
pub fn parse_number(s: &str) -> Result<f64, ValueError> {
    s.trim()
        .parse::<f64>()
        .map_err(|_| ValueError::NotANumber(s.to_string()))
}

/// A probability in percent: a number in 0..=100.
pub fn percent(v: f64) -> Result<f64, ValueError> {
    // Written so that NaN fails too.
    if !(0.0..=100.0).contains(&v) {
        return Err(ValueError::Percent(v));
    }
    Ok(v)
}

/// A time in seconds: a finite number >= 0 that fits a [`Duration`].
pub fn seconds(v: f64) -> Result<Duration, ValueError> {
    if !v.is_finite() || v < 0.0 {
        return Err(ValueError::Seconds(v));
    }
    Ok(Duration::try_from_secs_f64(v)?)
}

/// `--loss-down` and the other percentages: a number in 0..=100.
pub fn parse_percent(s: &str) -> Result<f64, ValueError> {
    percent(parse_number(s)?)
}

/// `--delay-down`, `--jitter-down`: seconds >= 0.
pub fn parse_seconds(s: &str) -> Result<Duration, ValueError> {
    seconds(parse_number(s)?)
}

/// `--ge-down`: `p,r[,1-h[,1-k]]` in percent, netem's `loss gemodel`
/// order; 1-h defaults to 100 and 1-k to 0.
pub fn parse_gilbert_elliott(s: &str) -> Result<GilbertElliott, ValueError> {
    let parts: Vec<&str> = s.split(',').collect();
    if !(2..=4).contains(&parts.len()) {
        return Err(ValueError::GilbertElliottArity(parts.len()));
    }
    let mut v = [0.0, 0.0, 100.0, 0.0];
    for (i, p) in parts.iter().enumerate() {
        let name = ["p", "r", "1-h", "1-k"][i];
        v[i] = parse_percent(p).map_err(|e| ValueError::GilbertElliottValue {
            name,
            error: Box::new(e),
        })?;
    }
    Ok(GilbertElliott {
        p: v[0],
        r: v[1],
        loss_bad: v[2],
        loss_good: v[3],
    })
}

/// `--outage-down`, `--faults-during-down`: `T1-T2`, seconds since the
/// emulator started, T1 before T2.
pub fn parse_outage(s: &str) -> Result<Outage, ValueError> {
    let (a, b) = s
        .split_once('-')
        .ok_or_else(|| ValueError::WindowForm(s.to_string()))?;
    let (start, end) = (parse_seconds(a)?, parse_seconds(b)?);
    if start >= end {
        return Err(ValueError::WindowOrder {
            start: start.as_secs_f64(),
            end: end.as_secs_f64(),
        });
    }
    Ok(Outage { start, end })
}

/// The link emulator's options as a file writes them: every key is a
/// `link-emu` flag without its leading dashes, every key is optional with
/// the flag's default, and unknown keys are refused. Numbers are TOML
/// numbers (percentages 0..=100, seconds >= 0); the Gilbert-Elliott model
/// and the time windows are strings in the flags' own form. Check it with
/// [`LinkSpec::resolve`].
///
/// ```toml
/// delay-down = 0.4
/// seed = 42
/// loss-down = 10
/// ge-down = "1,25,100,0"
/// jitter-down = 0.02
/// outage-down = ["5-7"]
/// faults-during-down = "5-19"
/// ```
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct LinkSpec {
    /// One-way delay a → b [s] (default 0).
    pub delay_down: Option<f64>,
    /// One-way delay b → a [s] (default 0).
    pub delay_up: Option<f64>,
    /// A delay a → b that moves with time, replacing `delay-down` ([`crate::profile`]:
    /// `"step:0=0.4,10=0.8"`, `"ramp:..."`, `"sine:..."`, `"file:PATH"`).
    pub delay_profile_down: Option<String>,
    /// A delay b → a that moves with time, replacing `delay-up`.
    pub delay_profile_up: Option<String>,
    /// Seed of every fault decision (default 1).
    pub seed: Option<u64>,

    /// Independent loss a → b [%] (default 0).
    pub loss_down: Option<f64>,
    /// Gilbert-Elliott bursty loss a → b, `"p,r[,1-h[,1-k]]"` [%] (default none).
    pub ge_down: Option<String>,
    /// Jitter a → b: extra delay uniform in [-J, +J] [s] (default 0).
    pub jitter_down: Option<f64>,
    /// Let jitter a → b reorder frames (default false: order kept).
    pub jitter_reorder_down: Option<bool>,
    /// Duplication a → b [%] (default 0).
    pub duplicate_down: Option<f64>,
    /// Reordering a → b: the frame skips delay and jitter [%] (default 0).
    pub reorder_down: Option<f64>,
    /// Single-bit corruption a → b [%] (default 0).
    pub corrupt_down: Option<f64>,
    /// Outages a → b, each `"T1-T2"` [s since start] (default none).
    #[serde(default)]
    pub outage_down: Vec<String>,
    /// Window `"T1-T2"` [s since start] outside which the random faults a → b
    /// are off (default: always on).
    pub faults_during_down: Option<String>,

    /// Independent loss b → a [%] (default 0).
    pub loss_up: Option<f64>,
    /// Gilbert-Elliott bursty loss b → a, `"p,r[,1-h[,1-k]]"` [%] (default none).
    pub ge_up: Option<String>,
    /// Jitter b → a: extra delay uniform in [-J, +J] [s] (default 0).
    pub jitter_up: Option<f64>,
    /// Let jitter b → a reorder frames (default false: order kept).
    pub jitter_reorder_up: Option<bool>,
    /// Duplication b → a [%] (default 0).
    pub duplicate_up: Option<f64>,
    /// Reordering b → a: the frame skips delay and jitter [%] (default 0).
    pub reorder_up: Option<f64>,
    /// Single-bit corruption b → a [%] (default 0).
    pub corrupt_up: Option<f64>,
    /// Outages b → a, each `"T1-T2"` [s since start] (default none).
    #[serde(default)]
    pub outage_up: Vec<String>,
    /// Window `"T1-T2"` [s since start] outside which the random faults b → a
    /// are off (default: always on).
    pub faults_during_up: Option<String>,
}

/// Why a [`LinkSpec`] is unusable: the key and what is wrong with its value,
/// e.g. ``"`loss-down`: must be a percentage in 0..=100, got 130"``.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("`{field}`: {error}")]
pub struct SpecError {
    /// The key (= the flag without dashes), e.g. `loss-down`.
    pub field: String,
    /// What is wrong with its value.
    pub error: ValueError,
}

/// A checked [`LinkSpec`]: everything a relay or a simulated link needs
/// besides the two endpoints.
#[derive(Debug, Clone, PartialEq)]
pub struct ResolvedLink {
    /// One-way delay a → b.
    pub delay_down: Duration,
    /// One-way delay b → a.
    pub delay_up: Duration,
    /// Seed of every fault decision (see [`Direction::seed`]).
    pub seed: u64,
    /// Faults a → b.
    pub faults_down: FaultConfig,
    /// Faults b → a.
    pub faults_up: FaultConfig,
}

#[cfg(feature = "relay")]
impl ResolvedLink {
    /// The relay between `a` and `b` with this link.
    pub fn relay_config(self, a: Endpoint, b: Endpoint) -> RelayConfig {
        RelayConfig {
            a,
            b,
            delay_down: self.delay_down,
            delay_up: self.delay_up,
            faults_down: self.faults_down,
            faults_up: self.faults_up,
            seed: self.seed,
        }
    }
}

/// The fault keys of one direction, borrowed from a [`LinkSpec`].
struct DirectionSpec<'a> {
    dir: Direction,
    loss: Option<f64>,
    ge: Option<&'a str>,
    jitter: Option<f64>,
    jitter_reorder: Option<bool>,
    duplicate: Option<f64>,
    reorder: Option<f64>,
    corrupt: Option<f64>,
    outages: &'a [String],
    during: Option<&'a str>,
    profile: Option<&'a str>,
}

impl DirectionSpec<'_> {
    /// The key of `base` in this direction, e.g. `loss-down`.
    fn key(&self, base: &str) -> String {
        format!("{base}-{}", self.dir.name())
    }

    fn faults(&self) -> Result<FaultConfig, SpecError> {
        let at = |base: &str| {
            let field = self.key(base);
            move |error| SpecError { field, error }
        };
        let pct = |base: &str, v: Option<f64>| v.map_or(Ok(0.0), percent).map_err(at(base));
        Ok(FaultConfig {
            loss: pct("loss", self.loss)?,
            gilbert_elliott: self
                .ge
                .map(parse_gilbert_elliott)
                .transpose()
                .map_err(at("ge"))?,
            jitter: self
                .jitter
                .map_or(Ok(Duration::ZERO), seconds)
                .map_err(at("jitter"))?,
            jitter_reorder: self.jitter_reorder.unwrap_or(false),
            duplicate: pct("duplicate", self.duplicate)?,
            reorder: pct("reorder", self.reorder)?,
            corrupt: pct("corrupt", self.corrupt)?,
            outages: self
                .outages
                .iter()
                .map(|s| parse_outage(s))
                .collect::<Result<_, _>>()
                .map_err(at("outage"))?,
            active: self
                .during
                .map(parse_outage)
                .transpose()
                .map_err(at("faults-during"))?,
            delay_profile: self
                .profile
                .map(crate::profile::DelayProfile::parse)
                .transpose()
                .map_err(|e| SpecError {
                    field: self.key("delay-profile"),
                    error: ValueError::Profile(e),
                })?,
        })
    }

    /// The flags of this direction, in `link-emu --help` order.
    fn args(&self, out: &mut Vec<String>) {
        push(out, self.key("loss"), self.loss);
        push(out, self.key("ge"), self.ge);
        push(out, self.key("jitter"), self.jitter);
        // A switch takes no value; false is its default.
        if self.jitter_reorder == Some(true) {
            out.push(format!("--{}", self.key("jitter-reorder")));
        }
        push(out, self.key("duplicate"), self.duplicate);
        push(out, self.key("reorder"), self.reorder);
        push(out, self.key("corrupt"), self.corrupt);
        for o in self.outages {
            push(out, self.key("outage"), Some(o));
        }
        push(out, self.key("faults-during"), self.during);
        push(out, self.key("delay-profile"), self.profile);
    }
}

/// `--key=value`, when there is a value. (`=` keeps a value that starts
/// with a dash from being read as a flag.) Numbers are written as `Display`
/// writes them, which parses back bit for bit.
fn push(out: &mut Vec<String>, key: String, value: Option<impl std::fmt::Display>) {
    if let Some(v) = value {
        out.push(format!("--{key}={v}"));
    }
}

impl LinkSpec {
    fn direction(&self, dir: Direction) -> DirectionSpec<'_> {
        match dir {
            Direction::Down => DirectionSpec {
                dir,
                loss: self.loss_down,
                ge: self.ge_down.as_deref(),
                jitter: self.jitter_down,
                jitter_reorder: self.jitter_reorder_down,
                duplicate: self.duplicate_down,
                reorder: self.reorder_down,
                corrupt: self.corrupt_down,
                outages: &self.outage_down,
                during: self.faults_during_down.as_deref(),
                profile: self.delay_profile_down.as_deref(),
            },
            Direction::Up => DirectionSpec {
                dir,
                loss: self.loss_up,
                ge: self.ge_up.as_deref(),
                jitter: self.jitter_up,
                jitter_reorder: self.jitter_reorder_up,
                duplicate: self.duplicate_up,
                reorder: self.reorder_up,
                corrupt: self.corrupt_up,
                outages: &self.outage_up,
                during: self.faults_during_up.as_deref(),
                profile: self.delay_profile_up.as_deref(),
            },
        }
    }

    /// Check every value, in the order of the keys above, and fill in the
    /// defaults. The first bad value is reported with its key.
    pub fn resolve(&self) -> Result<ResolvedLink, SpecError> {
        let delay = |field: &str, v: Option<f64>| {
            v.map_or(Ok(Duration::ZERO), seconds)
                .map_err(|error| SpecError {
                    field: field.to_string(),
                    error,
                })
        };
        Ok(ResolvedLink {
            delay_down: delay("delay-down", self.delay_down)?,
            delay_up: delay("delay-up", self.delay_up)?,
            seed: self.seed.unwrap_or(1),
            faults_down: self.direction(Direction::Down).faults()?,
            faults_up: self.direction(Direction::Up).faults()?,
        })
    }

    /// The `link-emu` flags that say the same, one `--key=value` element per
    /// set key (the switch `--jitter-reorder-*` alone, when true), so that
    /// `link-emu --a A --b B` followed by them resolves to what
    /// [`resolve`](LinkSpec::resolve) gives. Unset keys are left out, so
    /// they take the binary's defaults, which are the same. Values are
    /// passed as written; an invalid one is refused by `link-emu` itself,
    /// naming its flag.
    pub fn to_args(&self) -> Vec<String> {
        let mut out = Vec::new();
        push(&mut out, "delay-down".into(), self.delay_down);
        push(&mut out, "delay-up".into(), self.delay_up);
        push(&mut out, "seed".into(), self.seed);
        self.direction(Direction::Down).args(&mut out);
        self.direction(Direction::Up).args(&mut out);
        out
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    fn spec(text: &str) -> LinkSpec {
        toml::from_str(text).unwrap()
    }

    fn err(text: &str) -> String {
        spec(text).resolve().unwrap_err().to_string()
    }

    /// Every key set, both directions different (the command line's tests use it too).
    pub(crate) const EVERY_KEY: &str = r#"
        delay-down = 0.4
        delay-up = 0.05
        delay-profile-down = "step:0=0.4,10=0.8"
        delay-profile-up = "sine:0.05,0.01,5"
        seed = 42
        loss-down = 10
        ge-down = "1,25,100,0"
        jitter-down = 0.02
        jitter-reorder-down = true
        duplicate-down = 2.5
        reorder-down = 1
        corrupt-down = 5
        outage-down = ["5-7", "9.5-10"]
        faults-during-down = "4-19"
        loss-up = 0.5
        ge-up = "5,30"
        jitter-up = 0.001
        jitter-reorder-up = false
        duplicate-up = 100
        reorder-up = 0
        corrupt-up = 0.125
        outage-up = ["1-2"]
        faults-during-up = "0-60"
    "#;

    #[test]
    fn a_toml_table_means_what_the_flags_mean() {
        // The same values through the flags' own parsers, as the binary reads them.
        let p = |s| parse_percent(s).unwrap();
        let secs = |s| parse_seconds(s).unwrap();
        let window = |s| parse_outage(s).unwrap();
        let down = FaultConfig {
            loss: p("10"),
            gilbert_elliott: Some(parse_gilbert_elliott("1,25,100,0").unwrap()),
            jitter: secs("0.02"),
            jitter_reorder: true,
            duplicate: p("2.5"),
            reorder: p("1"),
            corrupt: p("5"),
            outages: vec![window("5-7"), window("9.5-10")],
            active: Some(window("4-19")),
            delay_profile: Some(crate::profile::DelayProfile::Steps(vec![
                (0.0, 0.4),
                (10.0, 0.8),
            ])),
        };
        let up = FaultConfig {
            loss: p("0.5"),
            gilbert_elliott: Some(parse_gilbert_elliott("5,30").unwrap()),
            jitter: secs("0.001"),
            jitter_reorder: false,
            duplicate: p("100"),
            reorder: p("0"),
            corrupt: p("0.125"),
            outages: vec![window("1-2")],
            active: Some(window("0-60")),
            delay_profile: Some(crate::profile::DelayProfile::Sine {
                mean: 0.05,
                amplitude: 0.01,
                period: 5.0,
                phase: 0.0,
            }),
        };
        let r = spec(EVERY_KEY).resolve().unwrap();
        assert_eq!(
            r,
            ResolvedLink {
                delay_down: secs("0.4"),
                delay_up: secs("0.05"),
                seed: 42,
                faults_down: down,
                faults_up: up,
            }
        );
        assert_eq!(r.faults_down.outages[1].start, 9500 * MS);
        assert_eq!(
            r.faults_up.gilbert_elliott,
            Some(GilbertElliott {
                p: 5.0,
                r: 30.0,
                loss_bad: 100.0,
                loss_good: 0.0
            })
        );
    }

    #[test]
    fn nothing_set_is_the_binary_defaults() {
        let r = spec("").resolve().unwrap();
        assert_eq!(r.delay_down, Duration::ZERO);
        assert_eq!(r.delay_up, Duration::ZERO);
        assert_eq!(r.seed, 1);
        assert!(r.faults_down.is_none() && r.faults_up.is_none());
        assert!(LinkSpec::default().to_args().is_empty());
        assert_eq!(LinkSpec::default(), spec(""));
    }

    #[test]
    fn unknown_keys_are_refused() {
        for text in ["los-down = 10", "loss = 10", "delay_down = 0.4", "[down]"] {
            let e = toml::from_str::<LinkSpec>(text).unwrap_err().to_string();
            assert!(e.contains("unknown field"), "{text}: {e}");
        }
        // Wrong types too: a window is a string, a percentage a number.
        assert!(toml::from_str::<LinkSpec>("outage-down = \"5-7\"").is_err());
        assert!(toml::from_str::<LinkSpec>("loss-down = \"10\"").is_err());
        assert!(toml::from_str::<LinkSpec>("seed = -1").is_err());
    }

    #[test]
    fn bad_values_name_their_key() {
        assert_eq!(
            err("loss-down = 130"),
            "`loss-down`: must be a percentage in 0..=100, got 130"
        );
        assert_eq!(
            err("corrupt-up = -1"),
            "`corrupt-up`: must be a percentage in 0..=100, got -1"
        );
        assert_eq!(
            err("duplicate-up = nan"),
            "`duplicate-up`: must be a percentage in 0..=100, got NaN"
        );
        assert_eq!(
            err("delay-up = -0.1"),
            "`delay-up`: must be a number of seconds >= 0, got -0.1"
        );
        assert_eq!(
            err("jitter-down = inf"),
            "`jitter-down`: must be a number of seconds >= 0, got inf"
        );
        assert_eq!(
            err("ge-up = \"1,2,300\""),
            "`ge-up`: 1-h must be a percentage in 0..=100, got 300"
        );
        assert_eq!(
            err("ge-down = \"5\""),
            "`ge-down`: expected p,r[,1-h[,1-k]] (2 to 4 percentages in 0..=100), got 1 values"
        );
        assert_eq!(
            err("outage-down = [\"1-2\", \"7-5\"]"),
            "`outage-down`: T1 must be before T2, got 7-5"
        );
        assert_eq!(
            err("faults-during-up = \"soon\""),
            "`faults-during-up`: expected T1-T2 in seconds, e.g. 5.0-7.0, got 'soon'"
        );
        let e = spec("reorder-down = 101").resolve().unwrap_err();
        assert_eq!(
            (e.field.as_str(), e.error),
            ("reorder-down", ValueError::Percent(101.0))
        );
    }

    #[test]
    fn the_parsers_say_what_the_binary_always_said() {
        fn e<T: std::fmt::Debug>(r: Result<T, ValueError>) -> String {
            r.unwrap_err().to_string()
        }
        assert_eq!(e(parse_number("x")), "'x' is not a number");
        assert_eq!(
            e(parse_percent("150")),
            "must be a percentage in 0..=100, got 150"
        );
        assert_eq!(
            e(parse_seconds("-0.1")),
            "must be a number of seconds >= 0, got -0.1"
        );
        assert_eq!(
            e(parse_seconds("1e30")),
            "cannot convert float seconds to Duration: value is either too big or NaN"
        );
        assert_eq!(e(parse_gilbert_elliott("x,2")), "p 'x' is not a number");
        assert_eq!(
            e(parse_outage("5")),
            "expected T1-T2 in seconds, e.g. 5.0-7.0, got '5'"
        );
        assert_eq!(e(parse_outage("3-3")), "T1 must be before T2, got 3-3");
        assert_eq!(parse_seconds(" 0.25 "), Ok(250 * MS));
        assert_eq!(
            parse_outage("0.5-1"),
            Ok(Outage {
                start: 500 * MS,
                end: 1000 * MS
            })
        );
    }

    #[test]
    fn to_args_writes_the_flags_and_round_trips() {
        let s = spec(EVERY_KEY);
        let args = s.to_args();
        assert_eq!(
            args,
            [
                "--delay-down=0.4",
                "--delay-up=0.05",
                "--seed=42",
                "--loss-down=10",
                "--ge-down=1,25,100,0",
                "--jitter-down=0.02",
                "--jitter-reorder-down",
                "--duplicate-down=2.5",
                "--reorder-down=1",
                "--corrupt-down=5",
                "--outage-down=5-7",
                "--outage-down=9.5-10",
                "--faults-during-down=4-19",
                "--delay-profile-down=step:0=0.4,10=0.8",
                "--loss-up=0.5",
                "--ge-up=5,30",
                "--jitter-up=0.001",
                "--duplicate-up=100",
                "--reorder-up=0",
                "--corrupt-up=0.125",
                "--outage-up=1-2",
                "--faults-during-up=0-60",
                "--delay-profile-up=sine:0.05,0.01,5",
            ]
        );
        // Every value is passed exactly as the spec holds it.
        for (k, v) in args
            .iter()
            .filter_map(|a| a.strip_prefix("--")?.split_once('='))
        {
            if let Ok(n) = v.parse::<f64>() {
                assert!(EVERY_KEY.contains(&format!("{k} = {n}")), "{k}={v}");
            }
        }
        // Numbers are written so that they parse back bit for bit.
        let odd = LinkSpec {
            delay_down: Some(0.1 + 0.2),
            loss_down: Some(100.0 / 3.0),
            jitter_up: Some(1e-9),
            ..LinkSpec::default()
        };
        let args = odd.to_args();
        assert_eq!(
            args,
            [
                "--delay-down=0.30000000000000004",
                "--loss-down=33.333333333333336",
                "--jitter-up=0.000000001"
            ]
        );
        assert_eq!(parse_number("0.30000000000000004"), Ok(0.1 + 0.2));
        assert_eq!(parse_number("33.333333333333336"), Ok(100.0 / 3.0));
    }

    #[test]
    #[cfg(feature = "relay")]
    fn a_resolved_link_makes_the_relay_config() {
        let a: Endpoint = "udpin:127.0.0.1:0".parse().unwrap();
        let b: Endpoint = "udpout:127.0.0.1:9".parse().unwrap();
        let r = spec(EVERY_KEY).resolve().unwrap();
        let cfg = r.clone().relay_config(a.clone(), b.clone());
        assert_eq!((cfg.a, cfg.b), (a, b));
        assert_eq!(
            (cfg.delay_down, cfg.delay_up, cfg.seed),
            (400 * MS, 50 * MS, 42)
        );
        assert_eq!(
            (cfg.faults_down, cfg.faults_up),
            (r.faults_down, r.faults_up)
        );
    }
}
