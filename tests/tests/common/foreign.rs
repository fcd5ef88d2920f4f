//! The foreign leader of `tests/peers/foreign_leader.py` (a pymavlink rover on a circle that
//! sends only HEARTBEAT, GLOBAL_POSITION_INT and ATTITUDE) and the scenario its tests follow
//! it with.

use super::{python_with_peers, root, Proc};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

/// The home the scenario and the foreign leader's lat/lon are about (the default,
/// ArduPilot SITL's).
pub const HOME: &str = "-35.363261,149.165230,584.0";
/// The foreign leader's circle: radius [m] and speed [m/s].
pub const RADIUS: f64 = 1.5;
pub const SPEED: f64 = 0.3;

/// Writes `dir/NAME.toml`: the paper's robots and two of its followers (0.5 m offsets, its
/// disturbances) behind a 0.4 s link, the kinematic predictor, `duration` seconds measured
/// from `from` on with no switch, the `[leader]` table's lines after its system id given by
/// `leader`.
pub fn external_scenario(
    dir: &Path,
    name: &str,
    duration: f64,
    from: f64,
    leader: &str,
) -> PathBuf {
    let text = format!(
        r#"name = "{name}"
predictor = "kinematic"
home = [{HOME}]

[time]
step = 0.001
duration = {duration:.1}

[link]
delay = 0.4

[plant]
mass = 0.2
inertia = 6.89e-5
hand = 0.045

[controller]
mass = 0.16
inertia = 1.2e-4
lambda = [1.0, 1.0]
k1 = [100.0, 100.0]
k2 = [100.0, 100.0]

[metrics]
from = {from:.1}
switch = {duration:.1}
after_switch_from = {duration:.1}

[leader]
system_id = 1
{leader}

[[followers]]
system_id = 2
initial = [-0.5, 0.5, 0.0, 0.0, 0.0]
disturbance = {{ kind = "paper", index = 1 }}
formation = [{{ at = 0.0, offset = [-0.5, 0.5] }}]

[[followers]]
system_id = 3
initial = [-0.5, -0.5, 0.0, 0.0, 0.0]
disturbance = {{ kind = "paper", index = 2 }}
formation = [{{ at = 0.0, offset = [-0.5, -0.5] }}]
"#
    );
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).expect("scenario file");
    path
}

/// Starts the foreign leader as system 1, sending to `udpout:127.0.0.1:PORT`: a rover on the
/// [`RADIUS`] circle at [`SPEED`] about `centre` ("X,Y", m north and east of [`HOME`]),
/// 10 Hz with up to 50 ms of send jitter, for `duration` seconds; logs in `dir/NAME.log`.
/// Returns once it said it is ready.
pub fn foreign_leader(port: u16, centre: &str, duration: f64, dir: &Path, name: &str) -> Proc {
    let mut cmd = Command::new(python_with_peers());
    cmd.arg(root().join("tests/peers/foreign_leader.py")).args([
        "--connect",
        &format!("udpout:127.0.0.1:{port}"),
        // One word: argparse would take a value starting with '-' for an option.
        &format!("--home={HOME}"),
        &format!("--centre={centre}"),
        "--radius",
        &RADIUS.to_string(),
        "--speed",
        &SPEED.to_string(),
        "--rate",
        "10",
        "--jitter",
        "0.05",
        "--duration",
        &duration.to_string(),
    ]);
    let mut p = Proc::spawn(name, cmd, &dir.join(format!("{name}.log")));
    p.ready_line(Duration::from_secs(20));
    p
}
