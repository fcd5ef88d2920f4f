//! `gcs view DIR`: a finished run's folder in the web view.

use crate::cmd::shared::*;
use anyhow::Context;
use station::Scenario;
use std::path::Path;

/// `gcs view DIR`: serves a finished run's folder with a time slider until a signal.
pub(crate) fn view(
    dir: &Path,
    config: Option<&Path>,
    http: &str,
    http_public: bool,
) -> anyhow::Result<()> {
    let scenario = config.map(Scenario::load).transpose()?;
    let addr = gcs::view::listen_addr(http, http_public)?;
    let (info, replay) = gcs::view::replay::load(dir, scenario.as_ref())
        .with_context(|| format!("reading the run in {}", dir.display()))?;
    let json = serde_json::to_string(&replay)?;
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
