//! The once-a-second status of `gcs up` / `gcs run` on stderr. On a terminal it is one screen
//! redrawn in place (cursor home, clear, like `top`) with a progress bar over the scenario's
//! length and the full status table; anywhere else (a pipe, a file, CI) one compact line per
//! second, so logs stay short and greppable.

use station::ground::GroundStation;

use station::vehicles::Role;
use std::io::{IsTerminal, Write};

/// Where the status goes and how.
#[derive(Debug, Clone, Copy)]
pub struct StatusScreen {
    tty: bool,
}

impl StatusScreen {
    /// In place when stderr is a terminal (and `TERM` is not `dumb`), compact lines otherwise.
    pub fn detect() -> Self {
        let dumb = std::env::var("TERM").is_ok_and(|t| t == "dumb");
        Self {
            tty: std::io::stderr().is_terminal() && !dumb,
        }
    }

    /// A screen of the given kind.
    pub fn new(tty: bool) -> Self {
        Self { tty }
    }

    /// Shows the status at station time `now`; `table` is the full status table.
    pub fn show(&self, station: &GroundStation, now: f64, table: &str) {
        let text = if self.tty {
            screen(station, now, table)
        } else {
            compact_line(station, now) + "\n"
        };
        // A closed stderr must not stop the formation.
        let _ = std::io::stderr().write_all(text.as_bytes());
    }
}

/// Lines the in-place screen keeps under its title (the live view's URL, a warning that the
/// run is unsigned off loopback), since whatever was printed before is cleared at each
/// redraw.
static NOTES: std::sync::Mutex<Vec<String>> = std::sync::Mutex::new(Vec::new());

/// Adds a line the screen keeps under its title.
pub fn set_note(line: String) {
    NOTES.lock().unwrap_or_else(|e| e.into_inner()).push(line);
}

/// The operator's input in progress (a system id being typed, a disarm to confirm).
static PROMPT: std::sync::Mutex<String> = std::sync::Mutex::new(String::new());

/// Sets the operator's input in progress the screen shows (empty: none).
pub fn set_prompt(text: String) {
    *PROMPT.lock().unwrap_or_else(|e| e.into_inner()) = text;
}

/// The operator's state: the clock paused, the vehicles held and by what, and the last few
/// actions; one line each, empty when the operator did nothing.
fn operator_lines(station: &GroundStation) -> String {
    let mut out = String::new();
    if station.paused() {
        out.push_str("PAUSED: every vehicle held by the operator (r resumes)\n");
    }
    let held: Vec<String> = station
        .commander()
        .vehicles()
        .iter()
        .filter(|(_, v)| !v.holds.is_empty())
        .map(|(id, v)| {
            let why: Vec<&str> = v.holds.iter().map(|h| h.name()).collect();
            format!("{id}({})", why.join(","))
        })
        .collect();
    if !held.is_empty() {
        out.push_str(&format!("held: {}\n", held.join(" ")));
    }
    let log = station.operator_log();
    for (at, action) in &log[log.len().saturating_sub(3)..] {
        out.push_str(&format!("operator at {at:.1} s: {}\n", action.label()));
    }
    let prompt = PROMPT.lock().unwrap_or_else(|e| e.into_inner()).clone();
    if !prompt.is_empty() {
        out.push_str(&format!("> {prompt}\n"));
    }
    out
}

/// The scenario's progress at `now` as `[#####.....]  41 %`, `width` cells wide.
pub fn progress_bar(fraction: f64, width: usize) -> String {
    let f = if fraction.is_finite() {
        fraction.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let full = (f * width as f64).round() as usize;
    format!(
        "[{}{}] {:3.0} %",
        "#".repeat(full),
        ".".repeat(width - full),
        f * 100.0
    )
}

/// The scenario's length [s].
fn duration(station: &GroundStation) -> f64 {
    let s = station.scenario();
    s.steps as f64 * s.dt
}

/// One screen: cursor home and clear, a title line with the progress bar, the table.
fn screen(station: &GroundStation, now: f64, table: &str) -> String {
    let total = duration(station);
    let t = station.scenario_time(now);
    let bar = progress_bar(t.map_or(0.0, |t| t / total), 40);
    let time = t.map_or("waiting for vehicles".into(), |t| {
        format!("{:.1} / {total:.1} s", t.max(0.0))
    });
    let note: String = NOTES
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .iter()
        .map(|n| format!("{n}\n"))
        .collect();
    // Clear to the end of the screen after the text, so a shorter table leaves no residue.
    format!(
        "\x1b[H\x1b[2J{} {}  {bar}  {time}\n{note}{}{table}\x1b[J",
        station.scenario().name,
        station.predictor(),
        operator_lines(station)
    )
}

/// One line: time and progress, vehicles up, the largest formation error now, the pooled
/// RMS so far, the largest round trip, drops, the loop's late ticks.
pub fn compact_line(station: &GroundStation, now: f64) -> String {
    let total = duration(station);
    let t = station
        .scenario_time(now)
        .map_or("waiting".to_string(), |t| {
            format!("t={:.1}/{total:.1}s", t.max(0.0))
        });
    let vehicles = station.vehicles();
    let up = vehicles
        .values()
        .filter(|v| v.state().name() == "up")
        .count();
    let mut err_max: Option<f64> = None;
    let mut rtt_max: Option<f64> = None;
    let mut drops = 0;
    for v in vehicles.values() {
        if let Role::Follower(i) = v.role {
            if let Some(e) = station.latest_formation_error(i) {
                err_max = Some(err_max.map_or(e, |m| m.max(e)));
            }
        }
        if let Some(r) = v.rtt {
            rtt_max = Some(rtt_max.map_or(r, |m| m.max(r)));
        }
        drops += v.drops.total();
    }
    let form = err_max.map_or("-".into(), |e| format!("{e:.4}"));
    let rms = if station.trace().rows.is_empty() {
        "-".to_string()
    } else {
        format!("{:.4}", station.summary().formation_rms)
    };
    let rtt = rtt_max.map_or("-".into(), |r| format!("{:.1}", r * 1e3));
    let load = station.load();
    let held = station
        .commander()
        .vehicles()
        .values()
        .filter(|v| !v.holds.is_empty())
        .count();
    format!(
        "{t} {} up {up}/{} form err max {form} m rms {rms} m rtt max {rtt} ms drops {drops} \
         late {}/{} max {:.1} ms{}{}{}",
        station.predictor(),
        vehicles.len(),
        load.late_ticks,
        load.ticks,
        load.max_lateness * 1e3,
        if station.degraded() {
            " CANNOT KEEP UP"
        } else {
            ""
        },
        if station.paused() { " PAUSED" } else { "" },
        if held > 0 {
            format!(" held {held}")
        } else {
            String::new()
        }
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use station::ground::StationConfig;
    use station::{PredictorKind, Scenario};

    #[test]
    fn progress_bar_fills_with_the_run() {
        assert_eq!(progress_bar(0.0, 4), "[....]   0 %");
        assert_eq!(progress_bar(0.5, 4), "[##..]  50 %");
        assert_eq!(progress_bar(2.0, 4), "[####] 100 %");
        assert_eq!(progress_bar(f64::NAN, 4), "[....]   0 %");
    }

    #[test]
    fn compact_line_is_one_line_and_the_screen_redraws_in_place() {
        let s = Scenario::paper();
        let station = GroundStation::new(&s, PredictorKind::Robust, StationConfig::default());
        let line = compact_line(&station, 0.0);
        assert!(!line.contains('\n'), "{line}");
        assert!(line.starts_with("waiting robust up 0/3"), "{line}");
        let sc = screen(&station, 0.0, "TABLE\n");
        assert!(sc.starts_with("\x1b[H\x1b[2J"), "{sc:?}");
        assert!(sc.contains("[........................................]"));
        assert!(sc.contains("TABLE"));
    }
}
