//! Regenerates the figures and numbers of docs/control.md:
//!
//! ```sh
//! cargo run --release -p gcs --example control_figures [-- OUT_DIR]   # default docs/figures
//! ```
//!
//! 1. The paper scenario on virtual time (`gcs::world`, robust predictor) with `sta` and
//!    `implicit-sta`: follower 1's torque over 50 ms after the switch, and the formation error.
//! 2. The network world with the link delay stepping 0.4 -> 0.8 s at 10 s, and ramping
//!    0.4 -> 0.8 s over 8-14 s (of the link's clock): the formation error with the constant
//!    0.4 s link, with the horizon fixed at 0.4 s, and with it measured; and the measured
//!    horizon against the link's delay.

use gcs::driver::DriverConfig;
use gcs::netsim::{NetWorld, NetWorldConfig};
use gcs::plot::{render_png, Figure, Series};
use gcs::simulate::ControllerChoice;
use gcs::world::World;
use link_emu::profile::DelayProfile;
use station::{PredictorKind, Scenario};
use std::path::{Path, PathBuf};
use std::time::Duration;
use vehicle_sim::ControllerKind;

fn figure(title: &str, y: &str, series: Vec<Series>, log_y: bool, switch: bool) -> Figure {
    Figure {
        title: title.to_string(),
        x_label: "time [s]".to_string(),
        y_label: y.to_string(),
        series,
        vertical_lines: if switch {
            vec![(15.0, "formation switch".to_string())]
        } else {
            vec![]
        },
        markers: vec![],
        log_y,
        equal_aspect: false,
    }
}

fn controllers(out: &Path) -> anyhow::Result<()> {
    let paper = Scenario::paper();
    let mut torque = Vec::new();
    let mut error = Vec::new();
    println!("paper scenario, robust predictor (gcs::world):");
    // The two discretizations of eq. (23); the stock law has its own comparison (README).
    for kind in [ControllerKind::Sta, ControllerKind::ImplicitSta] {
        let s = ControllerChoice::All(kind).apply(&paper);
        let (mut u, mut e) = (Vec::new(), Vec::new());
        let summary = World::new(&s, PredictorKind::Robust).run(|v| {
            if (20.0..20.05).contains(&v.t) {
                u.push((v.t, v.followers[0].input.torque));
            }
            let g = v
                .followers
                .iter()
                .map(|f| f.formation_error.powi(2))
                .sum::<f64>();
            e.push((v.t, g.sqrt().max(1e-5)));
        });
        println!(
            "  {:<13} form after {:.6} m, worst follower's tv force {:.4} N/s, tv torque {:.6} N m/s, \
             step rms force {:.3e} N, torque {:.3e} N m",
            kind.name(),
            summary.formation_rms_after_switch,
            summary.input.force_tv_per_s,
            summary.input.torque_tv_per_s,
            summary.input.force_step_rms,
            summary.input.torque_step_rms,
        );
        torque.push(Series {
            label: kind.name().to_string(),
            points: u,
        });
        error.push(Series {
            label: kind.name().to_string(),
            points: e,
        });
    }
    render_png(
        &out.join("controllers_torque.png"),
        &figure(
            "Follower 1's torque, 20.00-20.05 s, robust predictor",
            "torque [N m]",
            torque,
            false,
            false,
        ),
        1200,
        600,
    )?;
    render_png(
        &out.join("controllers_formation_error.png"),
        &figure(
            "Formation error, robust predictor",
            "|eps(t)| [m], followers stacked",
            error,
            true,
            true,
        ),
        1200,
        600,
    )?;
    Ok(())
}

/// One network-world run: `(t, |eps|)` per formation tick, the after-switch RMS, and
/// `(t, horizon of follower 2, link delay)` every 0.1 s of the link's clock.
type Run = (Vec<(f64, f64)>, f64, Vec<(f64, f64, f64)>);

fn network(file: &str, predictor: PredictorKind, out: &Path) -> anyhow::Result<Run> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let scenario = Scenario::load(&root.join("configs").join(file))?;
    let profile = scenario
        .link
        .delay_profile_down
        .as_deref()
        .map(DelayProfile::parse)
        .transpose()?;
    let dir = out.join(format!("run-{file}"));
    let driver = DriverConfig::simulated(scenario, predictor);
    let cfg = NetWorldConfig::for_scenario(driver, dir.clone())?;
    let mut world = NetWorld::new(&cfg)?;
    let mut horizons = Vec::new();
    for k in 1..=330 {
        world.run_until(Duration::from_millis(100 * k))?;
        let t = world.now().as_secs_f64();
        let delay = profile.as_ref().map_or(0.4, |p| p.at(t));
        let h = world
            .driver()
            .station()
            .measured()
            .map_or(0.4, |m| m.horizon(2));
        horizons.push((t, h, delay));
    }
    let outcome = world.finish()?;
    let text = std::fs::read_to_string(dir.join("formation.csv"))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let cols: Vec<usize> = (0..header.len())
        .filter(|&i| header[i].ends_with("_formation_error"))
        .collect();
    let rows = lines
        .map(|l| {
            let v: Vec<f64> = l
                .split(',')
                .map(|x| x.parse().unwrap_or(f64::NAN))
                .collect();
            let g: f64 = cols.iter().map(|&c| v[c] * v[c]).sum();
            (v[0], g.sqrt().max(1e-5))
        })
        .collect();
    std::fs::remove_dir_all(&dir)?;
    Ok((
        rows,
        outcome.net.summary.formation_rms_after_switch,
        horizons,
    ))
}

fn delays(out: &Path, predictor: PredictorKind) -> anyhow::Result<()> {
    let constant = network("paper.toml", predictor, out)?;
    println!(
        "network world, {} predictor: constant 0.4 s, form after {:.6} m",
        predictor.name(),
        constant.1
    );
    for (name, what, short) in [
        (
            "step",
            "delay step 0.4 -> 0.8 s at 10 s",
            "delay step at link 10 s",
        ),
        (
            "ramp",
            "delay ramp 0.4 -> 0.8 s over 8-14 s",
            "delay ramp over link 8-14 s",
        ),
    ] {
        let fixed = network(&format!("delay-{name}-fixed.toml"), predictor, out)?;
        let measured = network(&format!("delay-{name}-measured.toml"), predictor, out)?;
        println!(
            "  {what}: horizon fixed 0.4 s {:.6} m ({:.2}x), measured {:.6} m ({:.2}x)",
            fixed.1,
            fixed.1 / constant.1,
            measured.1,
            measured.1 / constant.1
        );
        let series = vec![
            Series {
                label: "link 0.4 s constant".into(),
                points: constant.0.clone(),
            },
            Series {
                label: "horizon fixed at 0.4 s".into(),
                points: fixed.0,
            },
            Series {
                label: "horizon measured".into(),
                points: measured.0,
            },
        ];
        let tag = format!("delay_{name}_{}", predictor.name());
        render_png(
            &out.join(format!("{tag}_formation_error.png")),
            &figure(
                &format!("Formation error, {short}, {}", predictor.name()),
                "|eps(t)| [m], followers stacked",
                series,
                true,
                true,
            ),
            1200,
            600,
        )?;
        let horizon = vec![
            Series {
                label: "link delay (down)".into(),
                points: measured.2.iter().map(|(t, _, d)| (*t, *d)).collect(),
            },
            Series {
                label: "measured horizon, follower 2".into(),
                points: measured.2.iter().map(|(t, h, _)| (*t, *h)).collect(),
            },
        ];
        render_png(
            &out.join(format!("{tag}_horizon.png")),
            &Figure {
                x_label: "link time [s]".into(),
                ..figure(
                    &format!("Measured horizon, {what}"),
                    "delay [s]",
                    horizon,
                    false,
                    false,
                )
            },
            1200,
            500,
        )?;
    }
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let out = std::env::args()
        .nth(1)
        .map_or_else(|| PathBuf::from("docs/figures"), PathBuf::from);
    std::fs::create_dir_all(&out)?;
    controllers(&out)?;
    delays(&out, PredictorKind::RobustKinematic)?;
    delays(&out, PredictorKind::Robust)?;
    println!("figures in {}", out.display());
    Ok(())
}
