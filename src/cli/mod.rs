//! Owns the `stitch4d` command line: argument parsing (clap) and dispatch to the
//! library. Each subcommand lives in its own file with an `Args` struct and `run`.

pub mod bag;
pub mod bench;
pub mod bench_bridge;
pub mod bench_ingest;
pub mod bench_learn;
pub mod bench_live;
pub mod bench_prepare;
pub mod bench_ros;
pub mod bench_scene;
pub mod bench_step;
pub mod bridge;
pub mod eval;
pub mod eval_depth;
pub mod ingest;
pub mod inspect;
pub mod launch;
pub mod live_eval;
pub mod param;
pub mod recon;
pub mod record;
pub mod replay;
pub mod synth;
pub mod train;
pub mod view;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// stitch4d — one shared 4D Gaussian scene from far-apart 360° cameras.
///
/// Typical flow: `stitch4d synth` makes a scene bag (or record your own cameras),
/// `stitch4d bag info` checks it, `stitch4d eval` reconstructs and scores it.
/// Set RUST_LOG=debug for more detail.
#[derive(Parser, Debug)]
#[command(name = "stitch4d", version, about, long_about)]
pub struct Cli {
    /// Input limits (JSON: any of max_image_width, max_image_height, max_image_pixels,
    /// max_record_bytes, max_chunk_bytes, max_chunk_expansion, max_cameras, max_frames,
    /// max_eval_views, max_scene_radius_m; the rest keep their defaults, see `stitch4d::limits`). Input over a
    /// limit is refused before it is allocated.
    #[arg(long, global = true, value_name = "FILE")]
    pub limits: Option<std::path::PathBuf>,
    #[command(subcommand)]
    pub command: Command,
}

// One value per process, parsed once: the size difference between subcommands' argument
// structs costs nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand, Debug)]
pub enum Command {
    // Variants without a doc comment take their help from the Args struct's doc comment
    // (examples, details); a variant doc comment would replace it.
    /// Inspect rosbag2 MCAP bags.
    Bag(bag::Args),
    /// Time the rasterizer (forward and backward) on synthetic scenes.
    Bench(bench::Args),
    /// Benchmark learning: fit one location's 120 views, PSNR vs iterations and time.
    BenchLearn(bench_learn::Args),
    BenchStep(bench_step::Args),
    BenchScene(bench_scene::Args),
    BenchBridge(bench_bridge::Args),
    BenchIngest(bench_ingest::Args),
    BenchPrepare(bench_prepare::Args),
    BenchLive(bench_live::Args),
    BenchRos(bench_ros::Args),
    Inspect(inspect::Args),
    Synth(synth::Args),
    Eval(eval::Args),
    EvalDepth(eval_depth::Args),
    Recon(recon::Args),
    Ingest(ingest::Args),
    Bridge(bridge::Args),
    Launch(launch::Args),
    LiveEval(live_eval::Args),
    Param(param::Args),
    Replay(replay::Args),
    Record(record::Args),
    /// Train the SpacetimeGS backbone on a scene bag's real views (checkpoints, PLY, PNG).
    Train(train::Args),
    View(view::Args),
}

/// Parses the command line (with its `--ros-args`), sets up logging and runs the
/// subcommand.
pub fn main() -> ExitCode {
    use clap::{CommandFactory, FromArgMatches};
    let mut top = Cli::command();
    top.build();
    let (argv, ros) = match resolve_ros_args(&top, std::env::args_os().collect(), None) {
        Ok(x) => x,
        Err(e) => e.exit(),
    };
    let matches = top.clone().get_matches_from(argv);
    let cli = match Cli::from_arg_matches(&matches) {
        Ok(c) => c,
        Err(e) => e.exit(),
    };
    init_logging();
    let mut command = cli.command;
    if let Some((name, sub)) = matches.subcommand() {
        let settings = match resolve_node_settings(&mut command, sub) {
            Ok(s) => s,
            Err(e) => {
                tracing::error!("{e}");
                return ExitCode::FAILURE;
            }
        };
        if let Some(cmd) = top.find_subcommand(name) {
            install_node_params(cmd, sub, ros, settings.as_ref());
        }
    }
    if let Err(e) = install_limits(cli.limits.as_deref()) {
        tracing::error!("{e}");
        return ExitCode::FAILURE;
    }
    if let Command::Launch(a) = &mut command {
        a.inherited_limits = cli.limits.clone();
    }
    let code = dispatch(command);
    report_peak_memory();
    code
}

/// The name a node of subcommand `sub` gets (`ros::node` is called with it): the
/// subcommand's name, `ingest_<camera>` for an ingest node.
fn node_base(sub: &str, plain: &[std::ffi::OsString], ros: &crate::ros::params::RosArgs) -> String {
    if sub != "ingest" {
        return sub.to_string();
    }
    let mut it = plain.iter().filter_map(|a| a.to_str());
    let mut camera = None;
    while let Some(a) = it.next() {
        if a == "--name" {
            camera = it.next().map(str::to_string);
        } else if let Some(v) = a.strip_prefix("--name=") {
            camera = Some(v.to_string());
        }
    }
    let camera = ros.param_text("name").or(camera).unwrap_or_default();
    format!("ingest_{camera}")
}

/// Splits off the `--ros-args` of `argv` and turns their parameters into flags of the
/// command they set: the subcommand named on the command line (`top` has subcommands),
/// or `top` itself for a node executable (`node`: its subcommand's name).
fn resolve_ros_args(
    top: &clap::Command,
    argv: Vec<std::ffi::OsString>,
    node: Option<&str>,
) -> Result<(Vec<std::ffi::OsString>, crate::ros::params::RosArgs), clap::Error> {
    use crate::ros::params;
    let bad = |e: String| top.clone().error(clap::error::ErrorKind::InvalidValue, e);
    let (mut plain, ros) = params::split_ros_args(argv).map_err(bad)?;
    if ros.sets_no_parameters() {
        return Ok((plain, ros));
    }
    let (cmd, sub) = match node {
        Some(sub) => (top, sub.to_string()),
        None => {
            // the first word that is not an option (or the value of --limits)
            let mut words = plain.iter().skip(1).filter_map(|a| a.to_str());
            let mut sub = None;
            while let Some(w) = words.next() {
                if w == "--limits" {
                    words.next();
                } else if !w.starts_with('-') {
                    sub = Some(w.to_string());
                    break;
                }
            }
            let sub = sub.ok_or_else(|| {
                bad(
                    "--ros-args parameters need a subcommand (e.g. stitch4d recon --ros-args -p …)"
                        .into(),
                )
            })?;
            let cmd = top
                .find_subcommand(&sub)
                .ok_or_else(|| bad(format!("unknown subcommand {sub:?}")))?;
            (cmd, sub)
        }
    };
    let fqn = params::fqn(&node_base(&sub, &plain, &ros), &ros);
    let extra = params::to_cli_args(cmd, &fqn, &ros).map_err(bad)?;
    plain.extend(extra);
    Ok((plain, ros))
}

/// A node command's settings (`crate::settings`): those of its `--config` file with the
/// flags given on top, put back into the command; returns them as JSON for the declared
/// parameters. Other commands: `None` (their flags are their settings).
fn resolve_node_settings(
    command: &mut Command,
    matches: &clap::ArgMatches,
) -> Result<Option<serde_json::Value>, crate::settings::SettingsError> {
    fn one<T: serde::Serialize + serde::de::DeserializeOwned + Clone>(
        file: Option<&std::path::Path>,
        settings: &mut T,
        matches: &clap::ArgMatches,
    ) -> Result<Option<serde_json::Value>, crate::settings::SettingsError> {
        *settings = crate::settings::resolve(settings, matches, file)?;
        Ok(serde_json::to_value(&*settings).ok())
    }
    match command {
        Command::Ingest(a) => one(a.config.as_deref(), &mut a.node, matches),
        Command::Bridge(a) => one(a.config.as_deref(), &mut a.node, matches),
        Command::Recon(a) => one(a.config.as_deref(), &mut a.node, matches),
        Command::View(a) => one(a.config.as_deref(), &mut a.node, matches),
        _ => Ok(None),
    }
}

/// Declares the node's settings (the values in effect: `settings`, a node's resolved
/// settings, where given) for `ros::node`.
fn install_node_params(
    cmd: &clap::Command,
    matches: &clap::ArgMatches,
    ros: crate::ros::params::RosArgs,
    settings: Option<&serde_json::Value>,
) {
    for opt in &ros.ignored {
        tracing::info!("--ros-args {opt}: accepted, not used by stitch4d (logging is RUST_LOG)");
    }
    crate::ros::params::install(crate::ros::params::NodeParams {
        declared: crate::ros::params::declared(cmd, matches, settings),
        ros,
    });
}

/// With `STITCH4D_REPORT_PEAK_RSS` set, logs the process's peak resident memory (Linux
/// `VmHWM`): how the memory bound of `crate::limits` is checked from outside.
fn report_peak_memory() {
    if std::env::var_os("STITCH4D_REPORT_PEAK_RSS").is_none() {
        return;
    }
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    if let Some(line) = status.lines().find(|l| l.starts_with("VmHWM:")) {
        eprintln!("peak RSS {}", line.trim_start_matches("VmHWM:").trim());
    }
}

/// The `stitch4d-recon` executable: `stitch4d recon` under its node name.
/// `stitch4d-recon`, `stitch4d-ingest`, `stitch4d-bridge`: one node per executable, the
/// same arguments as the subcommand.
pub fn recon_main() -> ExitCode {
    node_main::<recon::Args>("stitch4d-recon", Command::Recon)
}

pub fn ingest_main() -> ExitCode {
    node_main::<ingest::Args>("stitch4d-ingest", Command::Ingest)
}

pub fn bridge_main() -> ExitCode {
    node_main::<bridge::Args>("stitch4d-bridge", Command::Bridge)
}

/// The command line of node executable `name` (its subcommand's arguments and
/// `--limits`), built.
fn node_command<A: clap::Args>(name: &'static str) -> clap::Command {
    let mut cmd = A::augment_args(clap::Command::new(name).version(env!("CARGO_PKG_VERSION"))).arg(
        clap::Arg::new("limits")
            .long("limits")
            .value_name("FILE")
            .value_parser(clap::value_parser!(std::path::PathBuf))
            .help("Input limits (JSON; see `stitch4d --help`)"),
    );
    cmd.build();
    cmd
}

fn node_main<A: clap::Args + clap::FromArgMatches>(
    name: &'static str,
    wrap: fn(A) -> Command,
) -> ExitCode {
    let cmd = node_command::<A>(name);
    let sub = name.trim_start_matches("stitch4d-");
    let (argv, ros) = match resolve_ros_args(&cmd, std::env::args_os().collect(), Some(sub)) {
        Ok(x) => x,
        Err(e) => e.exit(),
    };
    let matches = cmd.clone().get_matches_from(argv);
    let args = match A::from_arg_matches(&matches) {
        Ok(a) => a,
        Err(e) => e.exit(),
    };
    init_logging();
    let mut command = wrap(args);
    let settings = match resolve_node_settings(&mut command, &matches) {
        Ok(s) => s,
        Err(e) => {
            tracing::error!("{e}");
            return ExitCode::FAILURE;
        }
    };
    install_node_params(&cmd, &matches, ros, settings.as_ref());
    let limits = matches.get_one::<std::path::PathBuf>("limits");
    if let Err(e) = install_limits(limits.map(|p| p.as_path())) {
        tracing::error!("{e}");
        return ExitCode::FAILURE;
    }
    dispatch(command)
}

/// Installs the input limits of a `--limits FILE` (none: the defaults stay).
fn install_limits(path: Option<&std::path::Path>) -> Result<(), String> {
    let Some(p) = path else {
        return Ok(());
    };
    std::fs::read_to_string(p)
        .map_err(|e| e.to_string())
        .and_then(|t| crate::limits::InputLimits::from_json(&t))
        .and_then(crate::limits::install)
        .map_err(|e| format!("--limits {}: {e}", p.display()))
}

fn dispatch(command: Command) -> ExitCode {
    let result: anyhow::Result<()> = match command {
        Command::Bag(a) => bag::run(a),
        Command::Bench(a) => bench::run(a),
        Command::BenchLearn(a) => bench_learn::run(a),
        Command::BenchStep(a) => bench_step::run(a),
        Command::BenchScene(a) => bench_scene::run(a),
        Command::BenchBridge(a) => bench_bridge::run(a),
        Command::BenchIngest(a) => bench_ingest::run(a),
        Command::BenchPrepare(a) => bench_prepare::run(a),
        Command::BenchLive(a) => bench_live::run(a),
        Command::Synth(a) => synth::run(a),
        Command::Inspect(a) => inspect::run(a),
        Command::Eval(a) => eval::run(a),
        Command::EvalDepth(a) => eval_depth::run(a),
        Command::Train(a) => train::run(a),
        Command::Recon(a) => recon::run(a),
        Command::Ingest(a) => ingest::run(a),
        Command::Bridge(a) => bridge::run(a),
        Command::Launch(a) => launch::run(a),
        Command::LiveEval(a) => live_eval::run(a),
        Command::BenchRos(a) => bench_ros::run(a),
        Command::Param(a) => param::run(a),
        Command::Replay(a) => replay::run(a),
        Command::Record(a) => record::run(a),
        Command::View(a) => view::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{}", error_text(&e));
            ExitCode::FAILURE
        }
    }
}

/// An error and its causes, each once, joined by ": ". A cause whose text is already in
/// the message is skipped: error types that print their `source` in their own message
/// (and also return it from `source()`) would otherwise show it twice.
pub fn error_text(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let t = cause.to_string();
        if out.contains(&t) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&t);
    }
    out
}

/// `tracing` to stderr, level from RUST_LOG (default info).
pub fn init_logging() {
    use tracing_subscriber::prelude::*;
    // Warnings of RustDDS 0.15.1 / ros2-client 0.12.1 that every participant prints on
    // a loopback-only graph and that say nothing wrong, shown as errors only (RUST_LOG
    // replaces the whole filter): the writer's "No locators for RtpsReaderProxy …" (a page
    // each, for proxies created before their locators are known), the sender's "Message
    // size = N" for every datagram over 1500 bytes, the listener's "No multicast joins
    // succeeded" (loopback has no multicast route; discovery goes over unicast), and
    // "ROS_DISTRO is not set"; and, off entirely, the sequence-number set's "max size (256)
    // exceeded … Truncating" error, logged for every NACK_FRAG of a large sample with more
    // than 256 fragments missing (a lossy link; the set is truncated to the RTPS bitmap's
    // 256 entries as the spec requires and repaired in later rounds): tens of MB of log per
    // minute, nothing lost
    let from_env = tracing_subscriber::EnvFilter::try_from_default_env().ok();
    let quiet_shutdown = from_env.is_none();
    let filter = from_env.unwrap_or_else(|| {
        tracing_subscriber::EnvFilter::new(
            "info,rustdds=warn,ros2_client=warn,rustdds::rtps::writer=error,\
             rustdds::network::udp_sender=error,rustdds::network::udp_listener=error,\
             ros2_client::distributions=error,rustdds::structure::sequence_number=off",
        )
    });
    // colour codes only on a terminal: logs piped to a file or another program stay plain
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let fmt = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_target(false)
        .with_ansi(ansi);
    let _ = tracing_subscriber::registry()
        .with(filter)
        .with(quiet_shutdown.then_some(BenignShutdownNoise))
        .with(fmt)
        .try_init();
}

/// Drops the two ERROR lines RustDDS 0.15.1 prints at every clean stop (and ros2-client's
/// about a publisher nobody has matched yet, [`is_unmatched_count_message`]), which tell a user
/// something failed when nothing did (issue 32): `leave_multicast_group: … No such device`
/// (a listener leaving, at drop, a multicast group that the loopback-only graph never let it
/// join; discovery ran over unicast) and `Cannot remove Writer|Reader … Disconnected`
/// (an endpoint dropped after its participant's event loop has already ended: there is
/// nothing left to remove it from). Only these exact messages from `rustdds` targets; any
/// other error, and these when RUST_LOG is set, are shown.
struct BenignShutdownNoise;

impl<S: tracing::Subscriber> tracing_subscriber::Layer<S> for BenignShutdownNoise {
    fn event_enabled(
        &self,
        event: &tracing::Event<'_>,
        _ctx: tracing_subscriber::layer::Context<'_, S>,
    ) -> bool {
        if *event.metadata().level() != tracing::Level::ERROR {
            return true;
        }
        let mut f = MessageAndTarget::default();
        event.record(&mut f);
        let target = f.target.as_deref().unwrap_or(event.metadata().target());
        !(target.starts_with("rustdds") && is_benign_shutdown_message(&f.message)
            || target.starts_with("ros2_client") && is_unmatched_count_message(&f.message))
    }
}

/// ros2-client 0.12.1 logs an ERROR when asked for the subscription count of a publisher
/// that no reader has matched yet (it keeps only matched ones in its table) and answers 0,
/// which is right: such a publisher has no subscriber. Our own nodes ask exactly then,
/// once, and say so themselves with a warning naming the topic and the domain
/// (`ros::unheard_message`), so this line told a user of an ERROR where nothing failed.
fn is_unmatched_count_message(m: &str) -> bool {
    m.starts_with("get_subscription_count: Publisher") && m.ends_with("not known to node.")
}

/// The message texts [`BenignShutdownNoise`] drops.
fn is_benign_shutdown_message(m: &str) -> bool {
    (m.starts_with("leave_multicast_group:") && m.contains("No such device"))
        || ((m.starts_with("Cannot remove Writer") || m.starts_with("Cannot remove Reader"))
            && m.contains("Disconnected"))
}

/// An event's message, and its `log` target when it came from the `log` crate (RustDDS
/// logs through `log`; `tracing-log` carries the target as a field).
#[derive(Default)]
struct MessageAndTarget {
    message: String,
    target: Option<String>,
}

impl tracing::field::Visit for MessageAndTarget {
    fn record_str(&mut self, field: &tracing::field::Field, value: &str) {
        match field.name() {
            "message" => self.message = value.to_string(),
            "log.target" => self.target = Some(value.to_string()),
            _ => {}
        }
    }

    fn record_debug(&mut self, field: &tracing::field::Field, value: &dyn std::fmt::Debug) {
        match field.name() {
            "message" => self.message = format!("{value:?}"),
            "log.target" => self.target = Some(format!("{value:?}")),
            _ => {}
        }
    }
}

/// A bag's file stem for output names ("bag" when the path has none).
pub fn bag_stem(path: &std::path::Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_else(|| "bag".into())
}

#[cfg(test)]
mod tests {

    #[test]
    fn only_the_benign_shutdown_errors_are_dropped() {
        assert!(is_benign_shutdown_message(
            "leave_multicast_group: Os { code: 19, kind: Uncategorized, message: \"No such device\" }"
        ));
        assert!(is_benign_shutdown_message(
            "Cannot remove Writer GUID {01.0f} : TrySendError::Disconnected(..)"
        ));
        assert!(is_benign_shutdown_message(
            "Cannot remove Reader GUID {01.0f} : TrySendError::Disconnected(..)"
        ));
        assert!(!is_benign_shutdown_message(
            "leave_multicast_group: Os { code: 1, message: \"Operation not permitted\" }"
        ));
        assert!(!is_benign_shutdown_message(
            "Cannot remove Writer GUID {01.0f} : TrySendError::Full(..)"
        ));
        assert!(!is_benign_shutdown_message(
            "Failed to send message to socket"
        ));
        assert!(is_unmatched_count_message(
            "get_subscription_count: Publisher GUID {01127d00c4662adee320a310 EntityId {[0, 0, 19] EntityKind::WRITER_NO_KEY_USER_DEFINED}} not known to node."
        ));
        assert!(!is_unmatched_count_message(
            "get_publisher_count: Subscription GUID {01} not known to node."
        ));
    }

    use super::*;

    #[derive(Debug, thiserror::Error)]
    #[error("topic /a message 3: {source}")]
    struct Outer {
        source: std::io::Error,
    }

    fn os(v: &[&str]) -> Vec<std::ffi::OsString> {
        v.iter().map(std::ffi::OsString::from).collect()
    }

    #[test]
    fn the_bundled_parameter_file_sets_every_node_of_its_suite() {
        use clap::FromArgMatches;
        let file = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/launch_configs/two_cameras.params.yaml"
        );
        let parse = |cmd: &clap::Command, sub: &str, extra: &[&str]| {
            let mut argv = vec![sub, "--ros-args"];
            argv.extend_from_slice(extra);
            argv.extend(["--params-file", file]);
            let (argv, _) = resolve_ros_args(cmd, os(&argv), Some(sub)).unwrap();
            cmd.clone().try_get_matches_from(argv).unwrap()
        };
        let cmd = node_command::<ingest::Args>("stitch4d-ingest");
        let m = parse(&cmd, "ingest", &["-p", "name:=cam1"]);
        let a = ingest::Args::from_arg_matches(&m).unwrap().node;
        assert_eq!((a.camera.name.as_str(), a.index), ("cam1", Some(1)));
        assert_eq!(a.camera.image_topic, "/cam1/image_raw");
        assert_eq!(a.camera.pose_topic.as_deref(), Some("/cam1/pose"));
        assert_eq!(a.dds.interfaces, ["127.0.0.1"]);
        let cmd = node_command::<bridge::Args>("stitch4d-bridge");
        let a = bridge::Args::from_arg_matches(&parse(&cmd, "bridge", &[]))
            .unwrap()
            .node;
        assert_eq!(a.cameras, ["cam0", "cam1"]);
        assert_eq!(
            (a.bridge.camera_height_m, a.bridge.lower_bound_ms),
            (Some(2.5), 90.0)
        );
        let cmd = node_command::<recon::Args>("stitch4d-recon");
        let m = parse(&cmd, "recon", &[]);
        let a = recon::Args::from_arg_matches(&m).unwrap();
        assert_eq!(a.node.cameras, Some(2));
        // the node declares what it runs with, defaults included
        let json = serde_json::to_value(&a.node).unwrap();
        let p = crate::ros::params::declared(&cmd, &m, Some(&json));
        let get = |n: &str| p.iter().find(|x| x.name == n).map(|x| x.value.clone());
        assert_eq!(
            get("cameras"),
            Some(ros2_client::ParameterValue::Integer(2))
        );
        assert_eq!(
            get("render_queue"),
            Some(ros2_client::ParameterValue::Integer(16))
        );
        assert_eq!(
            get("profile"),
            Some(ros2_client::ParameterValue::String("mini".into()))
        );
    }

    #[test]
    fn subcommands_take_ros_args_too() {
        use clap::{CommandFactory, FromArgMatches};
        let mut top = Cli::command();
        top.build();
        let argv = os(&[
            "stitch4d",
            "--limits",
            "l.json",
            "recon",
            "--ros-args",
            "-p",
            "render_queue:=3",
            "-p",
            "limits:=m.json",
        ]);
        let (argv, _) = resolve_ros_args(&top, argv, None).unwrap();
        let cli = Cli::from_arg_matches(&top.clone().try_get_matches_from(argv).unwrap()).unwrap();
        let Command::Recon(a) = cli.command else {
            panic!("not recon")
        };
        assert_eq!(a.node.recon.render_queue, 3);
        // an unknown parameter names the node and lists its parameters
        let argv = os(&["stitch4d", "recon", "--ros-args", "-p", "queue:=3"]);
        let e = resolve_ros_args(&top, argv, None).unwrap_err().to_string();
        assert!(
            e.contains("/stitch4d/recon has no parameter \"queue\"") && e.contains("render_queue"),
            "{e}"
        );
        let argv = os(&["stitch4d", "--ros-args", "-p", "queue:=3"]);
        let e = resolve_ros_args(&top, argv, None).unwrap_err().to_string();
        assert!(e.contains("need a subcommand"), "{e}");
    }

    #[test]
    fn error_text_prints_each_cause_once() {
        let inner = std::io::Error::other("truncated at byte 9");
        let e = anyhow::Error::new(Outer { source: inner }).context("reading x.mcap");
        assert_eq!(
            error_text(&e),
            "reading x.mcap: topic /a message 3: truncated at byte 9"
        );
        // a cause not in the message is still printed
        let e = anyhow::Error::new(std::io::Error::other("disk full")).context("writing y");
        assert_eq!(error_text(&e), "writing y: disk full");
    }
}
