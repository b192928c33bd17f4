//! `stitch4d launch CONFIG`: a whole node suite from a launch config.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context as _;

use crate::launch::{supervise, LaunchConfig, LaunchOutcome};
use crate::nodes::runtime::install_stop_signals;

/// Starts a node suite from a launch config (YAML; see launch_configs/ for examples and
/// src/launch/mod.rs for every field and its default): one `stitch4d ingest` per camera,
/// one `stitch4d bridge`, one `stitch4d recon`, each its own process with its output on
/// this terminal. SIGINT/SIGTERM stop every node cleanly (each gets SIGINT, then SIGTERM
/// if still running after the grace period, then SIGKILL). A node that exits on its own
/// is reported by name, the others are stopped, and the launch exits non-zero.
///
/// A config with a `demo:` section (launch_configs/demo.yaml) also replays a bag into the
/// cameras' topics and starts `stitch4d live-eval`, which scores the reconstruction node
/// at clock checkpoints against the bag's ground truth; when it has written its report
/// (live.md, live.json, anytime.png, sheets/) the suite is stopped and the launch exits 0.
///
///   stitch4d launch launch_configs/two_cameras.yaml
///   stitch4d launch launch_configs/demo.yaml
#[derive(clap::Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// The launch config.
    pub config: PathBuf,
    /// Stop the suite after this many seconds (default: run until SIGINT/SIGTERM).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Print the node command lines and exit.
    #[arg(long)]
    pub dry_run: bool,
    /// Also start the browser viewer (`stitch4d view`, http://127.0.0.1:8080/ unless the
    /// config's `viewer:` section says otherwise); the suite then stays up after the
    /// demo's report until stopped.
    #[arg(long)]
    pub viewer: bool,
    /// The launcher's own `--limits` file, passed on to the nodes when the config names
    /// none (set by `cli::main`, not a flag of its own).
    #[arg(skip)]
    pub inherited_limits: Option<PathBuf>,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let mut cfg = LaunchConfig::load(&a.config).map_err(anyhow::Error::msg)?;
    if cfg.limits.is_none() {
        cfg.limits = a.inherited_limits.clone();
    }
    if a.viewer && cfg.viewer.is_none() {
        cfg.viewer = Some(crate::settings::ViewerSettings::default());
        cfg.validate().map_err(anyhow::Error::msg)?;
    }
    // each node's settings file, for the run (kept after it: what each node ran with)
    let dir = std::env::temp_dir().join(format!("stitch4d-launch-{}", std::process::id()));
    let nodes = cfg.nodes(&dir).map_err(anyhow::Error::msg)?;
    if let Some(v) = &cfg.viewer {
        tracing::info!(
            "browser viewer on http://{}/{}",
            v.bind,
            if cfg.demo.is_some() {
                " — the suite stays up after the demo's report until Ctrl-C"
            } else {
                ""
            }
        );
    }
    let exe = std::env::current_exe().context("locating the stitch4d executable")?;
    if a.dry_run {
        for n in &nodes {
            println!("{} {}", exe.display(), n.args.join(" "));
            if let Some((path, yaml)) = &n.settings {
                println!("# {}\n{yaml}", path.display());
            }
        }
        return Ok(());
    }
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    if let Some(d) = a.duration {
        if !(d.is_finite() && d > 0.0) {
            anyhow::bail!("--duration {d} must be > 0");
        }
    }
    let stop = Arc::new(AtomicBool::new(false));
    install_stop_signals(&stop);
    tracing::info!(
        "launching {} nodes from {} (DDS domain {}, interfaces {:?}; node settings in {})",
        nodes.len(),
        a.config.display(),
        cfg.dds.domain_id,
        cfg.dds.interfaces,
        dir.display()
    );
    let outcome = supervise(
        &exe,
        &nodes,
        &stop,
        a.duration.map(Duration::from_secs_f64),
        Duration::from_secs(15),
    )
    .map_err(anyhow::Error::msg)?;
    match outcome {
        LaunchOutcome::Stopped => {
            tracing::info!("suite stopped");
            Ok(())
        }
        LaunchOutcome::Finished { node } => {
            match &cfg.demo {
                Some(d) => tracing::info!(
                    "{node} finished: the live report is {}",
                    d.out.join("live.md").display()
                ),
                None => tracing::info!("{node} finished; suite stopped"),
            }
            Ok(())
        }
        LaunchOutcome::NodeFailed { node, status } => {
            anyhow::bail!("node {node} failed ({status}); the suite was stopped")
        }
    }
}
