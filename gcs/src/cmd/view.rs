//! `gcs view DIR` / `gcs view FILE.tlog`: a finished run's folder, or a telemetry log of any
//! tool, in the web view.

use crate::cmd::shared::*;
use anyhow::Context;
use station::Scenario;
use std::path::Path;

/// `gcs view PATH`: serves a finished run's folder (a folder) or a tlog (a file) with a time
/// slider until a signal.
pub(crate) fn view(
    path: &Path,
    config: Option<&Path>,
    http: &str,
    http_public: bool,
    tiles: Option<&str>,
) -> anyhow::Result<()> {
    let scenario = config.map(Scenario::load).transpose()?;
    let addr = gcs::view::listen_addr(http, http_public)?;
    let tiles = tiles.map(gcs::view::map::Tiles::parse).transpose()?;
    let (mut info, json) = if path.is_dir() {
        let (info, replay) = gcs::view::replay::load(path, scenario.as_ref())
            .with_context(|| format!("reading the run in {}", path.display()))?;
        (info, serde_json::to_string(&replay)?)
    } else {
        let (info, replay) = gcs::view::tlog::load(path, scenario.as_ref())
            .with_context(|| format!("reading the telemetry log {}", path.display()))?;
        let f = replay.frames;
        tell!(
            "TLOG vehicles={} frames={} unknown={} undecoded={} bad={} bad_bytes={} truncated={} home={}",
            replay.vehicles.len(),
            f.frames,
            f.unknown,
            f.undecoded,
            f.bad,
            f.bad_bytes,
            f.truncated,
            replay.home_from.as_deref().unwrap_or("none")
        );
        (info, serde_json::to_string(&replay)?)
    };
    if tiles.is_some() && info.home.is_none() {
        anyhow::bail!(
            "--tiles: {} places no vehicle on the Earth (a folder's home comes from its \
             scenario: add --config FILE)",
            path.display()
        );
    }
    info.tiles = tiles.map(|t| t.template().to_string());
    tokio_runtime()?.block_on(async {
        let server = gcs::view::server::serve_replay(
            addr,
            &info,
            json,
            gcs::view::server::Limits::default(),
        )
        .await?;
        tell!("VIEW url={}", server.url());
        shutdown_signal().await;
        Ok(())
    })
}
