//! `gcs view DIR`: a finished run's folder read back for the page. It reads what every run
//! writes: the trace (`formation.csv` from `gcs up`, `gcs run` and `gcs simulate --network`;
//! one `trace_<predictor>.csv` per predictor from `gcs simulate`), `summary.json`, and when it
//! is there `vehicles.json` (link, round trip, rates, drops, the loop's lateness). Samples are
//! thinned to [`REPLAY_RATE`] for the page; the per-vehicle RMS is computed from every row.

use super::RunInfo;
use anyhow::{bail, Context};
use serde::Serialize;
use serde_json::Value;
use station::config::Scenario;
use std::path::{Path, PathBuf};

/// Samples per second kept for the page at most.
pub const REPLAY_RATE: f64 = 10.0;

/// Samples kept per run at most (a longer run is thinned further).
pub const MAX_SAMPLES: usize = 20_000;

/// One follower of a replayed run, sample by sample.
#[derive(Debug, Clone, Serialize, Default)]
pub struct FollowerTrack {
    /// Position (x, y) [m].
    pub pos: Vec<[f64; 2]>,
    /// The target it tracked [m].
    pub target: Vec<[f64; 2]>,
    /// Its slot, leader plus L_i(t), when the scenario is known (`--config`) [m].
    pub slot: Option<Vec<[f64; 2]>>,
    /// Formation error [m].
    pub err: Vec<f64>,
    /// RMS of its formation error over the metrics' window, from every row [m].
    pub rms: Option<f64>,
    /// Rows in that RMS.
    pub samples: u64,
}

/// One predictor's run.
#[derive(Debug, Clone, Serialize, Default)]
pub struct RunTrack {
    /// Predictor name.
    pub predictor: String,
    /// Its `summary.json` entry.
    pub summary: Option<Value>,
    /// Scenario time [s].
    pub t: Vec<f64>,
    /// The leader's position [m].
    pub leader: Vec<[f64; 2]>,
    /// The prediction that landed at t, `zeta_bar_o(t - r)` [m].
    pub arrived: Vec<[f64; 2]>,
    /// `|zeta_o(t) - zeta_bar_o(t - r)|`.
    pub prediction_error: Vec<f64>,
    /// `|eps(t)|`, followers stacked [m].
    pub formation_error: Vec<f64>,
    /// Followers in the scenario's order.
    pub followers: Vec<FollowerTrack>,
    /// Pooled RMS formation error over the metrics' window, from every row [m].
    pub formation_rms: Option<f64>,
    /// The CSV it came from.
    pub file: String,
}

/// A vehicle row of the replayed table (from `vehicles.json` when the run wrote one).
#[derive(Debug, Clone, Serialize, Default)]
pub struct VehicleRow {
    /// System id, when known.
    pub sysid: Option<u8>,
    /// `leader`, `follower1`, ...
    pub role: String,
    /// Link state at the end.
    pub link: Option<String>,
    /// The command handshake's phase at the end.
    pub mode: Option<String>,
    /// A stock vehicle's firmware's own words for a refusal, and its position's delivered
    /// rate, at the end.
    pub note: Option<String>,
    /// Mean round trip [ms].
    pub rtt_ms: Option<f64>,
    /// Messages per second at the end.
    pub rate: Option<f64>,
    /// Messages received.
    pub received: Option<u64>,
    /// Frames dropped.
    pub drops: Option<u64>,
    /// Largest telemetry lag [ms].
    pub lag_ms: Option<f64>,
}

/// Everything the page replays.
#[derive(Debug, Clone, Serialize, Default)]
pub struct Replay {
    /// One run per predictor (one for networked runs).
    pub runs: Vec<RunTrack>,
    /// Leader first, then followers.
    pub vehicles: Vec<VehicleRow>,
    /// The ground station's `loop` counters, when the run wrote `vehicles.json`.
    pub load: Option<Value>,
}

/// Reads the run in `dir`. With `scenario`, slots, switches, the delay and the metrics'
/// window come from it; without, the paper scenario's window (t >= 2 s) is used and the page
/// draws each follower's tracked target as its slot.
pub fn load(dir: &Path, scenario: Option<&Scenario>) -> anyhow::Result<(RunInfo, Replay)> {
    if !dir.is_dir() {
        bail!("{} is not a folder", dir.display());
    }
    let summary = read_json(&dir.join("summary.json"))?;
    let vehicles = read_json(&dir.join("vehicles.json"))?;
    let mut csvs: Vec<(String, PathBuf)> = Vec::new();
    let formation = dir.join("formation.csv");
    let summary_predictors: Vec<String> = summary
        .as_ref()
        .and_then(|s| s["predictors"].as_object())
        .map(|m| m.keys().cloned().collect())
        .unwrap_or_default();
    if formation.is_file() {
        let name = summary_predictors
            .first()
            .cloned()
            .unwrap_or_else(|| "run".into());
        csvs.push((name, formation));
    } else {
        let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
            .with_context(|| format!("reading {}", dir.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .collect();
        entries.sort();
        for p in entries {
            let name = p.file_name().and_then(|n| n.to_str()).unwrap_or_default();
            if let Some(k) = name
                .strip_prefix("trace_")
                .and_then(|n| n.strip_suffix(".csv"))
            {
                csvs.push((k.to_string(), p.clone()));
            }
        }
    }
    if csvs.is_empty() {
        bail!(
            "{} holds no run: expected formation.csv (gcs up, gcs run, gcs simulate --network) \
             or trace_<predictor>.csv (gcs simulate)",
            dir.display()
        );
    }
    let from = scenario.map_or(Scenario::paper().metrics.from, |s| s.metrics.from);
    let mut runs = Vec::new();
    for (name, path) in &csvs {
        let text = read_regular(path)?;
        let mut run = parse_trace(&text, from, scenario)
            .with_context(|| format!("reading {}", path.display()))?;
        run.predictor = name.clone();
        run.summary = summary
            .as_ref()
            .and_then(|s| s["predictors"].get(name))
            .cloned();
        run.file = path
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_default();
        runs.push(run);
    }
    let followers = runs[0].followers.len();
    if let Some(s) = scenario {
        if s.followers.len() != followers {
            bail!(
                "the scenario has {} followers but the run in {} has {followers}",
                s.followers.len(),
                dir.display()
            );
        }
    }
    let table = vehicle_rows(vehicles.as_ref(), followers, scenario);
    let duration = runs
        .iter()
        .filter_map(|r| r.t.last().copied())
        .fold(0.0, f64::max);
    let info = RunInfo {
        mode: "replay",
        scenario: summary
            .as_ref()
            .and_then(|s| s["scenario"].as_str())
            .or(scenario.map(|s| s.name.as_str()))
            .unwrap_or("?")
            .to_string(),
        predictors: runs.iter().map(|r| r.predictor.clone()).collect(),
        delay: scenario.map(|s| s.delay),
        duration: Some(duration),
        switches: scenario.map(super::switch_times).unwrap_or_default(),
        metrics_from: from,
        followers,
        dir: Some(dir.display().to_string()),
        source: "station",
        leader: true,
        home: scenario.map(|s| [s.home.lat(), s.home.lon()]),
        tiles: None,
    };
    let replay = Replay {
        runs,
        vehicles: table,
        load: vehicles.as_ref().and_then(|v| v.get("loop").cloned()),
    };
    Ok((info, replay))
}

/// The largest file `gcs view` reads [bytes]: a 1000-follower run's trace is about 100 MB.
pub const MAX_FILE_BYTES: u64 = 1 << 30;

/// Reads `path` as text if it is a regular file (after symlinks) of at most
/// [`MAX_FILE_BYTES`] ([`read_regular_bytes`]).
pub fn read_regular(path: &Path) -> anyhow::Result<String> {
    String::from_utf8(read_regular_bytes(path)?)
        .with_context(|| format!("reading {}", path.display()))
}

/// Reads `path`'s bytes if it is a regular file (after symlinks) of at most
/// [`MAX_FILE_BYTES`]: a FIFO, a device such as `/dev/zero` or a file that grows past the
/// limit while read is refused with its name, never read until memory runs out.
pub fn read_regular_bytes(path: &Path) -> anyhow::Result<Vec<u8>> {
    use std::io::Read;
    let meta = std::fs::metadata(path).with_context(|| format!("reading {}", path.display()))?;
    if !meta.is_file() {
        bail!(
            "{}: not a regular file; gcs view reads only files",
            path.display()
        );
    }
    if meta.len() > MAX_FILE_BYTES {
        bail!(
            "{}: {} bytes, more than the {MAX_FILE_BYTES} gcs view reads",
            path.display(),
            meta.len()
        );
    }
    let file = std::fs::File::open(path).with_context(|| format!("reading {}", path.display()))?;
    let mut bytes = Vec::new();
    file.take(MAX_FILE_BYTES + 1)
        .read_to_end(&mut bytes)
        .with_context(|| format!("reading {}", path.display()))?;
    if bytes.len() as u64 > MAX_FILE_BYTES {
        bail!(
            "{}: grew past {MAX_FILE_BYTES} bytes while read",
            path.display()
        );
    }
    Ok(bytes)
}

fn read_json(path: &Path) -> anyhow::Result<Option<Value>> {
    if !path.exists() {
        return Ok(None);
    }
    let text = read_regular(path)?;
    Ok(Some(
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?,
    ))
}

/// Parses a trace CSV (the layout of [`station::metrics::write_csv_header`]).
fn parse_trace(text: &str, from: f64, scenario: Option<&Scenario>) -> anyhow::Result<RunTrack> {
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().context("empty file")?.split(',').collect();
    let col = |name: &str| -> anyhow::Result<usize> {
        header
            .iter()
            .position(|h| *h == name)
            .with_context(|| format!("no column {name}"))
    };
    let (t, lx, ly, px, py, pe) = (
        col("t")?,
        col("leader_x")?,
        col("leader_y")?,
        col("pred_x")?,
        col("pred_y")?,
        col("prediction_error")?,
    );
    let mut fcols = Vec::new();
    for i in 1.. {
        let Ok(x) = col(&format!("f{i}_x")) else {
            break;
        };
        fcols.push([
            x,
            col(&format!("f{i}_y"))?,
            col(&format!("f{i}_target_x"))?,
            col(&format!("f{i}_target_y"))?,
            col(&format!("f{i}_formation_error"))?,
        ]);
    }
    let mut rows: Vec<Vec<f64>> = Vec::new();
    for (n, line) in lines.enumerate() {
        if line.is_empty() {
            continue;
        }
        let f: Result<Vec<f64>, _> = line.split(',').map(str::parse::<f64>).collect();
        match f {
            Ok(f) if f.len() == header.len() => rows.push(f),
            // A run cut short (kill -9) may end in a half-written row.
            _ if n + 2 == text.lines().count() => break,
            _ => bail!("row {} is not {} numbers", n + 2, header.len()),
        }
    }
    let mut run = RunTrack {
        followers: vec![FollowerTrack::default(); fcols.len()],
        ..RunTrack::default()
    };
    let span = rows.last().map_or(0.0, |r| r[t]) - rows.first().map_or(0.0, |r| r[t]);
    let step = (1.0 / REPLAY_RATE).max(span / MAX_SAMPLES as f64);
    let mut next = f64::NEG_INFINITY;
    let mut pooled = (0.0, 0u64);
    let mut sums = vec![(0.0, 0u64); fcols.len()];
    let last = rows.len().saturating_sub(1);
    for (k, r) in rows.iter().enumerate() {
        if r[t] >= from {
            for (s, c) in sums.iter_mut().zip(&fcols) {
                s.0 += r[c[4]] * r[c[4]];
                s.1 += 1;
                pooled.0 += r[c[4]] * r[c[4]];
                pooled.1 += 1;
            }
        }
        if r[t] < next && k != last {
            continue;
        }
        next = r[t] + step - 1e-9;
        run.t.push(r[t]);
        run.leader.push([r[lx], r[ly]]);
        run.arrived.push([r[px], r[py]]);
        run.prediction_error.push(r[pe]);
        run.formation_error
            .push(fcols.iter().map(|c| r[c[4]].powi(2)).sum::<f64>().sqrt());
        for (i, (f, c)) in run.followers.iter_mut().zip(&fcols).enumerate() {
            f.pos.push([r[c[0]], r[c[1]]]);
            f.target.push([r[c[2]], r[c[3]]]);
            f.err.push(r[c[4]]);
            if let Some(s) = scenario.and_then(|s| s.followers.get(i)) {
                let off = s.schedule.offset(r[t]);
                f.slot
                    .get_or_insert_with(Vec::new)
                    .push([r[lx] + off[0], r[ly] + off[1]]);
            }
        }
    }
    for (f, (sum, n)) in run.followers.iter_mut().zip(sums) {
        f.samples = n;
        f.rms = (n > 0).then(|| (sum / n as f64).sqrt());
    }
    run.formation_rms = (pooled.1 > 0).then(|| (pooled.0 / pooled.1 as f64).sqrt());
    Ok(run)
}

/// Sum of every number in `v` (a drop counter object).
fn total(v: &Value) -> u64 {
    match v {
        Value::Number(n) => n.as_u64().unwrap_or(0),
        Value::Object(m) => m.values().map(total).sum(),
        _ => 0,
    }
}

/// A stock vehicle's note from its `vehicles.json` entry: each stream's mean delivered rate
/// and its firmware's words for a refusal.
fn replay_note(v: &Value) -> Option<String> {
    let mut parts = Vec::new();
    for r in v["streams"]["delivered"].as_array().into_iter().flatten() {
        if let (Some(m), Some(hz)) = (r["message"].as_str(), r["mean_hz"].as_f64()) {
            parts.push(format!("{m} {hz:.1} Hz"));
        }
    }
    if let Some(r) = v["command"]["reason"].as_str() {
        parts.push(format!("firmware: {r}"));
    }
    (!parts.is_empty()).then(|| parts.join("; "))
}

/// The table: from `vehicles.json` when there, else the roles the trace implies.
fn vehicle_rows(
    doc: Option<&Value>,
    followers: usize,
    scenario: Option<&Scenario>,
) -> Vec<VehicleRow> {
    // A run without vehicles.json (`gcs simulate`) names no system id; its scenario does.
    let ids: Vec<Option<u8>> = match scenario {
        Some(s) => s.robots().map(|r| Some(r.system_id)).collect(),
        None => vec![None; followers + 1],
    };
    let mut rows: Vec<VehicleRow> = std::iter::once("leader".to_string())
        .chain((1..=followers).map(|i| format!("follower{i}")))
        .zip(ids)
        .map(|(role, sysid)| VehicleRow {
            role,
            sysid,
            ..VehicleRow::default()
        })
        .collect();
    let Some(vehicles) = doc.and_then(|d| d["vehicles"].as_object()) else {
        return rows;
    };
    for (id, v) in vehicles {
        let Some(row) = rows.iter_mut().find(|r| v["role"] == r.role.as_str()) else {
            continue;
        };
        row.sysid = id.parse().ok();
        row.link = v["link"].as_str().map(str::to_string);
        row.mode = v["command"]["phase"].as_str().map(str::to_string);
        row.note = replay_note(v);
        row.rtt_ms = v["rtt_mean"].as_f64().map(|r| r * 1e3);
        row.rate = v["rate"].as_f64();
        row.received = v["received"].as_u64();
        row.drops = Some(total(&v["drops"]));
        row.lag_ms = v["lag"]["max"].as_f64().map(|l| l * 1e3);
    }
    rows
}

#[cfg(test)]
mod tests {
    use super::*;

    const CSV: &str = "t,leader_x,leader_y,leader_vx,leader_vy,pred_x,pred_y,pred_vx,pred_vy,prediction_error,f1_x,f1_y,f1_vx,f1_vy,f1_target_x,f1_target_y,f1_formation_error\n\
        0,0,0,0,0,0,0,0,0,0.5,1,1,0,0,1,1,3\n\
        2,1,0,0,0,1,0,0,0,0.1,2,1,0,0,2,1,4\n\
        2.05,1,0,0,0,1,0,0,0,0.1,2,1,0,0,2,1,2\n\
        3,1,0,0,0,1,0,0,0,0.1,2,1,0,0,2,1,2\n";

    #[test]
    fn trace_is_thinned_but_rms_uses_every_row() {
        let run = parse_trace(CSV, 2.0, None).unwrap();
        // 2.05 is within 0.1 s of 2: thinned away; the last row is always kept.
        assert_eq!(run.t, vec![0.0, 2.0, 3.0]);
        assert_eq!(run.followers[0].err, vec![3.0, 4.0, 2.0]);
        assert_eq!(run.followers[0].samples, 3);
        let rms = ((16.0 + 4.0 + 4.0) / 3.0f64).sqrt();
        assert!((run.followers[0].rms.unwrap() - rms).abs() < 1e-12);
        assert_eq!(run.formation_rms, run.followers[0].rms);
    }

    #[test]
    fn a_half_written_last_row_is_ignored_a_bad_row_is_not() {
        let cut = format!("{CSV}4,1,0,0");
        assert_eq!(parse_trace(&cut, 2.0, None).unwrap().t.len(), 3);
        let bad = CSV.replacen("2.05,1", "2.05,x", 1);
        let e = parse_trace(&bad, 2.0, None).unwrap_err().to_string();
        assert!(e.contains("row 4"), "{e}");
    }

    #[test]
    fn only_regular_files_are_read_so_a_device_or_a_fifo_cannot_hang_or_fill_it() {
        let dir = std::env::temp_dir().join(format!("gcs-view-special-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // A trace that links to /dev/zero would be read until memory ran out.
        let zero = dir.join("trace_robust.csv");
        let _ = std::fs::remove_file(&zero);
        std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
        let e = format!("{:#}", load(&dir, None).unwrap_err());
        assert!(e.contains("not a regular file"), "{e}");
        // A FIFO nobody writes to would block the read for ever.
        std::fs::remove_file(&zero).unwrap();
        let made = std::process::Command::new("mkfifo")
            .arg(&zero)
            .status()
            .unwrap();
        assert!(made.success());
        let e = format!("{:#}", load(&dir, None).unwrap_err());
        assert!(e.contains("not a regular file"), "{e}");
        std::fs::remove_file(&zero).unwrap();
        std::fs::write(&zero, CSV).unwrap();
        assert!(load(&dir, None).is_ok());
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_folder_without_a_run_is_refused() {
        let dir = std::env::temp_dir().join(format!("gcs-view-empty-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let e = load(&dir, None).unwrap_err().to_string();
        assert!(e.contains("holds no run"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
