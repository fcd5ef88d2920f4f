//! The link emulator's fault flags as a clap argument group, for `link-emu`
//! itself and for any program that takes the same flags (feature `cli`).
//!
//! [`FaultFlags`] holds every flag of `link-emu` except `--a`, `--b` and
//! `--delay-down`: `--delay-up`, `--seed` and the fault flags of both
//! directions, spelt as the [`LinkSpec`] keys. Flatten it into a clap parser
//! and lay it over a spec with [`FaultFlags::apply`], which writes only the
//! flags that were given:
//!
//! ```
//! use clap::Parser;
//! use link_emu::cli::FaultFlags;
//! use link_emu::spec::LinkSpec;
//!
//! #[derive(Parser)]
//! struct Cli {
//!     #[command(flatten)]
//!     faults: FaultFlags,
//! }
//!
//! // As read from a scenario file.
//! let mut spec = LinkSpec { loss_down: Some(5.0), seed: Some(9), ..LinkSpec::default() };
//! let cli = Cli::try_parse_from(["prog", "--loss-down", "10", "--outage-down", "19-21"]).unwrap();
//! cli.faults.apply(&mut spec);
//! assert_eq!(spec.loss_down, Some(10.0)); // given: overrides the file
//! assert_eq!(spec.seed, Some(9)); // not given: the file's value stays
//! assert_eq!(spec.outage_down, ["19-21"]);
//! ```
//!
//! The value parsers check with [`spec`](crate::spec)'s own, whose messages
//! clap prints after "invalid value 'X' for '--flag <VALUE>':", so every
//! error names its flag; they keep the value as written, as a scenario file
//! would hold it.

use crate::spec::{self, LinkSpec, ValueError};

/// Value parser of a time in seconds (`--delay-down`, `--jitter-up`, ...):
/// a number >= 0 that fits a [`Duration`](std::time::Duration), kept as the
/// number written.
pub fn seconds(s: &str) -> Result<f64, ValueError> {
    spec::parse_seconds(s)?;
    spec::parse_number(s)
}

/// Value parser of a Gilbert-Elliott model (`--ge-down`): checked with
/// [`spec::parse_gilbert_elliott`], kept as written.
pub fn gilbert_elliott(s: &str) -> Result<String, ValueError> {
    spec::parse_gilbert_elliott(s)?;
    Ok(s.to_string())
}

/// Value parser of a time window `T1-T2` (`--outage-down`,
/// `--faults-during-down`): checked with [`spec::parse_outage`], kept as
/// written.
pub fn window(s: &str) -> Result<String, ValueError> {
    spec::parse_outage(s)?;
    Ok(s.to_string())
}

/// Value parser of a delay profile (`--delay-profile-down`): checked with
/// [`crate::profile::DelayProfile::parse`] (a `file:` profile is read), kept as written.
pub fn delay_profile(s: &str) -> Result<String, ValueError> {
    crate::profile::DelayProfile::parse(s)?;
    Ok(s.to_string())
}

/// `Some` overrides, `None` keeps.
fn set<T: Clone>(key: &mut Option<T>, flag: &Option<T>) {
    if flag.is_some() {
        key.clone_from(flag);
    }
}

/// Declares [`FaultFlags`] with the fault flags of each direction spelt
/// once, so the two directions cannot drift apart. The field names are the
/// [`LinkSpec`] keys. (`help = concat!(..)` rather than doc comments, which
/// clap reads before `concat!` expands.)
macro_rules! fault_flags {
    ($($dir:literal: $loss:ident, $ge:ident, $jitter:ident, $jitter_reorder:ident,
       $duplicate:ident, $reorder:ident, $corrupt:ident, $outage:ident, $during:ident;)*) => {
        /// `link-emu`'s flags other than `--a`, `--b` and `--delay-down`, to
        /// `#[command(flatten)]` into a clap parser. Each field is the
        /// [`LinkSpec`] key of the same name, as its flag gave it: `None`
        /// (empty for the repeatable `--outage-*`, `false` for the switches
        /// `--jitter-reorder-*`) when the flag was not given, so that
        /// [`apply`](FaultFlags::apply) can leave that key alone. Values are
        /// checked as they are parsed, with the messages of
        /// [`spec`](crate::spec). The defaults the help text states are
        /// [`LinkSpec::resolve`]'s, for keys that nothing sets.
        #[derive(Debug, Clone, Default, PartialEq, clap::Args)]
        pub struct FaultFlags {
            #[arg(long, help = "One-way delay b -> a in seconds; default 0.", value_parser = seconds, value_name = "SECONDS")]
            pub delay_up: Option<f64>,
            #[arg(long, help = "Seed of every fault decision; the same seed and traffic give the same faults; default 1.")]
            pub seed: Option<u64>,
            #[arg(long, help = "Delay a -> b that moves with time, instead of --delay-down: step:T=D,... | ramp:T=D,... | sine:MEAN,AMPLITUDE,PERIOD[,PHASE] | file:PATH (lines `T D`); T seconds since start, D seconds in [0, 60].", value_parser = delay_profile, value_name = "PROFILE")]
            pub delay_profile_down: Option<String>,
            #[arg(long, help = "Delay b -> a that moves with time, instead of --delay-up (forms as --delay-profile-down).", value_parser = delay_profile, value_name = "PROFILE")]
            pub delay_profile_up: Option<String>,
            $(
                #[arg(long, help = concat!("Independent loss ", $dir, ", percent (netem `loss`); default 0."), value_parser = spec::parse_percent, value_name = "PERCENT")]
                pub $loss: Option<f64>,
                #[arg(long, help = concat!("Gilbert-Elliott bursty loss ", $dir, ": p,r[,1-h[,1-k]] in percent (netem `loss gemodel`); 1-h defaults to 100, 1-k to 0."), value_parser = gilbert_elliott, value_name = "P,R,1-H,1-K")]
                pub $ge: Option<String>,
                #[arg(long, help = concat!("Jitter ", $dir, ": extra delay uniform in [-J, +J] seconds (netem `delay D J distribution uniform`); default 0."), value_parser = seconds, value_name = "SECONDS")]
                pub $jitter: Option<f64>,
                #[arg(long, help = concat!("Let jitter ", $dir, " reorder frames, as netem does; by default order is kept."))]
                pub $jitter_reorder: bool,
                #[arg(long, help = concat!("Duplication ", $dir, ", percent: the frame is released twice (netem `duplicate`); default 0."), value_parser = spec::parse_percent, value_name = "PERCENT")]
                pub $duplicate: Option<f64>,
                #[arg(long, help = concat!("Reordering ", $dir, ", percent: the frame skips delay and jitter and overtakes those waiting (netem `reorder P% gap 1`); default 0."), value_parser = spec::parse_percent, value_name = "PERCENT")]
                pub $reorder: Option<f64>,
                #[arg(long, help = concat!("Corruption ", $dir, ", percent: one random bit of one random byte is flipped (netem `corrupt`); default 0."), value_parser = spec::parse_percent, value_name = "PERCENT")]
                pub $corrupt: Option<f64>,
                #[arg(long, help = concat!("Outage ", $dir, ": T1-T2 in seconds since start; frames arriving in [T1, T2) are dropped. Repeatable."), value_parser = window, value_name = "T1-T2")]
                pub $outage: Vec<String>,
                #[arg(long, help = concat!("Apply the random faults ", $dir, " only to frames arriving in [T1, T2) seconds since start; outside, only the delay (and outages) apply."), value_parser = window, value_name = "T1-T2")]
                pub $during: Option<String>,
            )*
        }

        impl FaultFlags {
            /// Writes the flags that were given into `spec` and leaves every
            /// other key as it is: a flag overrides the key of its name. The
            /// `--outage-*` given replace that direction's whole list; a
            /// `--jitter-reorder-*` switch given sets its key to `true` (a
            /// switch cannot say `false`). `--delay-down` is not among these
            /// flags, so its key is never touched.
            pub fn apply(&self, spec: &mut LinkSpec) {
                set(&mut spec.delay_up, &self.delay_up);
                set(&mut spec.seed, &self.seed);
                set(&mut spec.delay_profile_down, &self.delay_profile_down);
                set(&mut spec.delay_profile_up, &self.delay_profile_up);
                $(
                    set(&mut spec.$loss, &self.$loss);
                    set(&mut spec.$ge, &self.$ge);
                    set(&mut spec.$jitter, &self.$jitter);
                    if self.$jitter_reorder {
                        spec.$jitter_reorder = Some(true);
                    }
                    set(&mut spec.$duplicate, &self.$duplicate);
                    set(&mut spec.$reorder, &self.$reorder);
                    set(&mut spec.$corrupt, &self.$corrupt);
                    if !self.$outage.is_empty() {
                        spec.$outage.clone_from(&self.$outage);
                    }
                    set(&mut spec.$during, &self.$during);
                )*
            }
        }
    };
}

fault_flags! {
    "a -> b": loss_down, ge_down, jitter_down, jitter_reorder_down, duplicate_down, reorder_down,
        corrupt_down, outage_down, faults_during_down;
    "b -> a": loss_up, ge_up, jitter_up, jitter_reorder_up, duplicate_up, reorder_up,
        corrupt_up, outage_up, faults_during_up;
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::{CommandFactory, Parser};

    /// Another program's parser: its own flags, and the fault flags flattened in.
    #[derive(Debug, Parser)]
    #[command(name = "prog")]
    struct Prog {
        /// A flag of the program's own.
        #[arg(long)]
        scenario: Option<String>,
        #[command(flatten)]
        faults: FaultFlags,
    }

    fn parse(flags: &[&str]) -> Result<Prog, clap::Error> {
        Prog::try_parse_from(std::iter::once("prog").chain(flags.iter().copied()))
    }

    /// `spec` with the flags laid over it.
    fn over(spec: &LinkSpec, flags: &[&str]) -> LinkSpec {
        let mut spec = spec.clone();
        parse(flags).unwrap().faults.apply(&mut spec);
        spec
    }

    /// Every key set, both directions different.
    fn file() -> LinkSpec {
        toml::from_str(crate::spec::tests::EVERY_KEY).unwrap()
    }

    #[test]
    fn delay_profiles_are_checked_as_parsed_and_land_in_their_keys() {
        let got = over(
            &LinkSpec::default(),
            &[
                "--delay-profile-down",
                "step:0=0.4,10=0.8",
                "--delay-profile-up=sine:0.1,0.05,4",
            ],
        );
        assert_eq!(got.delay_profile_down.as_deref(), Some("step:0=0.4,10=0.8"));
        assert_eq!(got.delay_profile_up.as_deref(), Some("sine:0.1,0.05,4"));
        for (value, want) in [
            ("step:0=0.4,10=-1", "[0, 60]"),
            ("ramp:0=0.4,5=NaN", "finite"),
            ("step:5=0.4,1=0.8", "strictly increasing"),
            ("file:/nonexistent/delays.txt", "/nonexistent/delays.txt:0:"),
        ] {
            let e = parse(&["--delay-profile-down", value])
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("--delay-profile-down <PROFILE>") && e.contains(want),
                "{value}: {e}"
            );
        }
    }

    #[test]
    fn the_parser_is_well_formed() {
        Prog::command().debug_assert();
    }

    #[test]
    fn absent_flags_keep_the_spec() {
        let p = parse(&[]).unwrap();
        assert_eq!(p.faults, FaultFlags::default());
        assert_eq!(over(&file(), &[]), file());
        assert_eq!(over(&LinkSpec::default(), &[]), LinkSpec::default());
        // The program's own flags are not the faults'.
        let p = parse(&["--scenario", "s.toml"]).unwrap();
        assert_eq!(p.scenario.as_deref(), Some("s.toml"));
        assert_eq!(p.faults, FaultFlags::default());
    }

    #[test]
    fn given_flags_override_their_key_only() {
        let got = over(
            &file(),
            &[
                "--loss-down",
                "30",
                "--ge-up",
                "2,40",
                "--outage-down",
                "19-21",
                "--faults-during-down",
                "5-19",
                "--seed",
                "3",
                "--delay-up",
                "0.25",
                "--jitter-reorder-up",
                "--corrupt-up=0",
            ],
        );
        let want = LinkSpec {
            loss_down: Some(30.0),
            ge_up: Some("2,40".into()),
            // The given outages replace the file's list.
            outage_down: vec!["19-21".into()],
            faults_during_down: Some("5-19".into()),
            seed: Some(3),
            delay_up: Some(0.25),
            jitter_reorder_up: Some(true),
            corrupt_up: Some(0.0),
            ..file()
        };
        assert_eq!(got, want);
        // Over an empty spec, only the given keys are set.
        let got = over(
            &LinkSpec::default(),
            &[
                "--duplicate-up",
                "20",
                "--outage-up",
                "1-2",
                "--outage-up",
                "3-4",
            ],
        );
        let want = LinkSpec {
            duplicate_up: Some(20.0),
            outage_up: vec!["1-2".into(), "3-4".into()],
            ..LinkSpec::default()
        };
        assert_eq!(got, want);
        // An absent switch does not turn the file's `true` off.
        assert_eq!(
            over(&file(), &["--seed", "1"]).jitter_reorder_down,
            Some(true)
        );
    }

    #[test]
    fn every_key_but_delay_down_is_a_flag() {
        // `to_args` writes one flag per set key; all but `--delay-down`
        // parse here and give the spec back.
        let args = file().to_args();
        let flags: Vec<&str> = args
            .iter()
            .map(String::as_str)
            .filter(|a| !a.starts_with("--delay-down"))
            .collect();
        assert_eq!(flags.len(), args.len() - 1);
        let from_flags = over(
            &LinkSpec {
                delay_down: Some(0.4),
                ..LinkSpec::default()
            },
            &flags,
        );
        // All but `jitter-reorder-up = false`, which a switch cannot say
        // (and which is its default).
        let want = LinkSpec {
            jitter_reorder_up: None,
            ..file()
        };
        assert_eq!(from_flags, want);
        assert_eq!(from_flags.resolve(), file().resolve());
        // And there is nothing else: no endpoints, no delay a -> b.
        for other in ["--a", "--b", "--delay-down"] {
            assert!(parse(&[other, "0"]).is_err(), "{other}");
        }
    }

    #[test]
    fn bad_values_are_refused_naming_the_flag() {
        for (flag, value) in [
            ("--loss-down", "130"),
            ("--delay-up", "-0.5"),
            ("--jitter-up", "inf"),
            ("--ge-down", "1,2,300"),
            ("--outage-up", "7-5"),
            ("--faults-during-down", "5"),
            ("--seed", "-1"),
        ] {
            let e = parse(&[&format!("{flag}={value}")])
                .unwrap_err()
                .to_string();
            assert!(
                e.contains(&format!("invalid value '{value}' for '{flag} <")),
                "{e}"
            );
        }
        let e = parse(&["--loss-down", "130"]).unwrap_err().to_string();
        assert!(
            e.contains("': must be a percentage in 0..=100, got 130\n"),
            "{e}"
        );
    }
}
