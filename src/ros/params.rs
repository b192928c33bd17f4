//! Owns node settings as ROS 2 parameters: the `--ros-args` part of a command line
//! (`-p NAME:=VALUE`, `--params-file FILE`, `-r __node:=…`, `-r __ns:=…`, `-r FROM:=TO`),
//! how parameters become the node's command-line settings, and the parameters a node
//! declares on the graph.
//!
//! One mechanism for settings: every command-line setting of a node *is* its parameter,
//! named like the flag with `_` for `-` (`--render-queue` ↔ `render_queue`, a positional
//! argument by its name, e.g. `bag`). Parameters from `--ros-args` are turned into those
//! flags before the command line is parsed, so defaults, types and validation are the
//! command's own (`stitch4d recon --help` documents each one), and an unknown parameter is
//! an error that lists the node's parameters. After start the node declares every setting
//! with the value in effect (flags not given: their default; optional settings not given:
//! not set), so `ros2 param list|get|describe` show what the node runs with. Parameters are
//! read-only while the node runs: a `set` is refused with the reason (restart with
//! `-p NAME:=VALUE`), because the settings shape the model and the topics.
//!
//! Parameter files are the ROS 2 YAML format (`NODE: {ros__parameters: {…}}`); NODE is
//! matched against the node's fully qualified name (`/stitch4d/recon`) with `*` (within a
//! name) and `**` (any names) wildcards, or is the node's base name alone (`recon`).
//! Later items win: files and `-p` in the order given, as rcl does.

use std::ffi::OsString;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

use ros2_client::{Parameter, ParameterValue};

/// The value of a settings type when no flag is given: clap's defaults, the one place
/// they are written.
pub fn clap_defaults<T: clap::Args + clap::FromArgMatches>() -> T {
    let cmd = T::augment_args(clap::Command::new("defaults").no_binary_name(true));
    let parsed = cmd
        .try_get_matches_from(Vec::<String>::new())
        .and_then(|m| T::from_arg_matches(&m));
    match parsed {
        Ok(t) => t,
        // a settings type whose fields all have defaults cannot fail here; the unit test
        // `every_settings_type_has_defaults` parses each one
        Err(e) => panic!("a settings type has a field without a default: {e}"),
    }
}

/// Implements `Default` as [`clap_defaults`].
macro_rules! defaults_from_clap {
    ($($t:ty),* $(,)?) => {$(
        impl Default for $t {
            fn default() -> Self {
                $crate::ros::params::clap_defaults::<$t>()
            }
        }
    )*};
}
pub(crate) use defaults_from_clap;

/// The leaves of a settings value as (name, value), nested settings flattened: what a
/// node declares as its ROS parameters.
pub fn leaves(v: &serde_json::Value) -> Vec<(String, serde_json::Value)> {
    let mut out = Vec::new();
    if let serde_json::Value::Object(map) = v {
        for (k, v) in map {
            if v.is_object() {
                out.extend(leaves(v));
            } else {
                out.push((k.clone(), v.clone()));
            }
        }
    }
    out
}

/// One item of `--ros-args` that sets parameters, in command-line order.
#[derive(Debug, Clone, PartialEq)]
enum ParamItem {
    /// `-p NAME:=VALUE` (VALUE in YAML syntax).
    One(String, serde_yaml::Value),
    /// `--params-file FILE`.
    File(std::path::PathBuf),
}

/// The `--ros-args` sections of a command line.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RosArgs {
    items: Vec<ParamItem>,
    /// `-r __node:=NAME`.
    pub node_name: Option<String>,
    /// `-r __ns:=/NS`.
    pub namespace: Option<String>,
    /// `-r FROM:=TO` for topics (full names).
    pub remaps: Vec<(String, String)>,
    /// Options accepted for compatibility and not acted on (logged at start).
    pub ignored: Vec<String>,
}

impl RosArgs {
    /// True when no parameter is set (by `-p` or a file).
    pub fn sets_no_parameters(&self) -> bool {
        self.items.is_empty()
    }

    /// The text of the last `-p NAME:=VALUE` for `name` (the node's own name may come
    /// from one, before any file can be matched against it).
    pub fn param_text(&self, name: &str) -> Option<String> {
        self.items.iter().rev().find_map(|i| match i {
            ParamItem::One(n, v) if n == name => scalar_text(n, v).ok(),
            _ => None,
        })
    }
}

/// Splits `argv` into the plain command line and its `--ros-args` sections (each runs
/// to a lone `--` or the end, as in rcl).
pub fn split_ros_args(argv: Vec<OsString>) -> Result<(Vec<OsString>, RosArgs), String> {
    let mut plain = Vec::new();
    let mut ros = RosArgs::default();
    let mut it = argv.into_iter();
    while let Some(a) = it.next() {
        if a != "--ros-args" {
            plain.push(a);
            continue;
        }
        // one section
        while let Some(a) = it.next() {
            let a = a
                .into_string()
                .map_err(|a| format!("--ros-args: {a:?} is not UTF-8"))?;
            let mut value = |flag: &str| {
                it.next()
                    .and_then(|v| v.into_string().ok())
                    .ok_or_else(|| format!("--ros-args: {flag} needs a value"))
            };
            match a.as_str() {
                "--" => break,
                "-p" | "--param" => {
                    let v = value(&a)?;
                    let (name, val) = v
                        .split_once(":=")
                        .ok_or_else(|| format!("--ros-args {a} {v:?}: expected NAME:=VALUE"))?;
                    if name.is_empty() {
                        return Err(format!("--ros-args {a} {v:?}: the parameter has no name"));
                    }
                    let val: serde_yaml::Value = serde_yaml::from_str(val)
                        .map_err(|e| format!("--ros-args {a} {v:?}: {e}"))?;
                    ros.items.push(ParamItem::One(name.to_string(), val));
                }
                "--params-file" => ros.items.push(ParamItem::File(value(&a)?.into())),
                "-r" | "--remap" => {
                    let v = value(&a)?;
                    let (from, to) = v
                        .split_once(":=")
                        .ok_or_else(|| format!("--ros-args {a} {v:?}: expected FROM:=TO"))?;
                    // a remap may name the node it applies to (`node:from:=to`); ours are
                    // one node per process, so it applies here
                    let from = from.rsplit(':').next().unwrap_or(from);
                    match from {
                        "__node" | "__name" => ros.node_name = Some(to.to_string()),
                        "__ns" => {
                            if !to.starts_with('/') {
                                return Err(format!(
                                    "--ros-args {a} {v:?}: a namespace must start with /"
                                ));
                            }
                            ros.namespace = Some(to.to_string());
                        }
                        _ if from.starts_with('/') && to.starts_with('/') => {
                            ros.remaps.push((from.to_string(), to.to_string()))
                        }
                        _ => {
                            return Err(format!(
                                "--ros-args {a} {v:?}: topic remaps use full names \
                                 (/from:=/to)"
                            ))
                        }
                    }
                }
                "--log-level" | "-e" | "--enclave" | "--log-config-file" => {
                    let v = value(&a)?;
                    ros.ignored.push(format!("{a} {v}"));
                }
                "--disable-rosout-logs"
                | "--enable-rosout-logs"
                | "--disable-stdout-logs"
                | "--enable-stdout-logs"
                | "--disable-external-lib-logs"
                | "--enable-external-lib-logs" => ros.ignored.push(a),
                other => {
                    return Err(format!(
                        "--ros-args: {other:?} is not supported (supported: -p NAME:=VALUE, \
                         --params-file FILE, -r __node:=NAME, -r __ns:=/NS, -r /FROM:=/TO)"
                    ))
                }
            }
        }
    }
    Ok((plain, ros))
}

/// The parameter name of a command-line argument: its id, which for a node's settings is
/// the field name, the YAML key and the flag with `_` for `-` (`crate::settings`).
fn param_name(arg: &clap::Arg) -> String {
    arg.get_id().as_str().replace('-', "_")
}

/// The names a parameter of `arg` is also known by: its flag and the flag's old spellings
/// (`--time-unit` of `time_unit_s`, `--interface` of `interfaces`), with `_` for `-`.
fn param_aliases(arg: &clap::Arg) -> Vec<String> {
    let mut out: Vec<String> = arg.get_long().into_iter().map(str::to_string).collect();
    out.extend(
        arg.get_all_aliases()
            .unwrap_or_default()
            .into_iter()
            .map(str::to_string),
    );
    out.into_iter().map(|l| l.replace('-', "_")).collect()
}

/// Arguments of `cmd` that are settings (not `--help`/`--version`).
fn settings(cmd: &clap::Command) -> impl Iterator<Item = &clap::Arg> {
    cmd.get_arguments().filter(|a| {
        !matches!(
            a.get_action(),
            clap::ArgAction::Help
                | clap::ArgAction::HelpShort
                | clap::ArgAction::HelpLong
                | clap::ArgAction::Version
        )
    })
}

/// Does a parameter-file key name this node? `fqn` is `/ns/name`.
fn key_matches(key: &str, fqn: &str) -> bool {
    let base = fqn.rsplit('/').next().unwrap_or(fqn);
    if !key.starts_with('/') && !key.contains('*') {
        return key == base;
    }
    let key: Vec<&str> = key.trim_start_matches('/').split('/').collect();
    let name: Vec<&str> = fqn.trim_start_matches('/').split('/').collect();
    glob_segments(&key, &name)
}

fn glob_segments(key: &[&str], name: &[&str]) -> bool {
    match key.split_first() {
        None => name.is_empty(),
        Some((&"**", rest)) => (0..=name.len()).any(|i| glob_segments(rest, &name[i..])),
        Some((k, rest)) => match name.split_first() {
            Some((n, nrest)) => glob_one(k, n) && glob_segments(rest, nrest),
            None => false,
        },
    }
}

/// `*` matches any run of characters within one name.
fn glob_one(pat: &str, s: &str) -> bool {
    match pat.split_once('*') {
        None => pat == s,
        Some((head, tail)) => {
            s.starts_with(head)
                && (head.len()..=s.len()).any(|i| s.is_char_boundary(i) && glob_one(tail, &s[i..]))
        }
    }
}

/// The parameters a params file sets for node `fqn`, in file order.
fn params_from_file(
    path: &std::path::Path,
    fqn: &str,
) -> Result<Vec<(String, serde_yaml::Value)>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let doc: serde_yaml::Value =
        serde_yaml::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let serde_yaml::Value::Mapping(nodes) = doc else {
        return Err(format!(
            "{}: a parameter file maps node names to {{ros__parameters: …}}",
            path.display()
        ));
    };
    let mut out = Vec::new();
    for (key, body) in nodes {
        let key = key
            .as_str()
            .ok_or_else(|| format!("{}: node names must be strings", path.display()))?;
        if !key_matches(key, fqn) {
            continue;
        }
        let params = body.get("ros__parameters").ok_or_else(|| {
            format!(
                "{}: {key}: expected a ros__parameters section",
                path.display()
            )
        })?;
        let serde_yaml::Value::Mapping(params) = params else {
            return Err(format!(
                "{}: {key}.ros__parameters must be a mapping",
                path.display()
            ));
        };
        for (name, value) in params {
            let name = name.as_str().ok_or_else(|| {
                format!("{}: {key}: parameter names must be strings", path.display())
            })?;
            if value.is_mapping() {
                return Err(format!(
                    "{}: {key}.ros__parameters.{name}: nested parameters are not settings of \
                     this node",
                    path.display()
                ));
            }
            out.push((name.to_string(), value.clone()));
        }
    }
    Ok(out)
}

/// A YAML scalar as the command line spells it.
fn scalar_text(name: &str, v: &serde_yaml::Value) -> Result<String, String> {
    match v {
        serde_yaml::Value::String(s) => Ok(s.clone()),
        serde_yaml::Value::Number(n) => Ok(n.to_string()),
        serde_yaml::Value::Bool(b) => Ok(b.to_string()),
        _ => Err(format!(
            "parameter {name}: expected a single value, got {v:?}"
        )),
    }
}

/// The command-line arguments that parameters `ros` set for node `fqn` of command `cmd`
/// (appended to the plain command line before parsing).
pub fn to_cli_args(cmd: &clap::Command, fqn: &str, ros: &RosArgs) -> Result<Vec<OsString>, String> {
    let mut cmd = cmd.clone();
    cmd.build();
    let mut pairs: Vec<(String, serde_yaml::Value)> = Vec::new();
    for item in &ros.items {
        match item {
            ParamItem::One(n, v) => pairs.push((n.clone(), v.clone())),
            ParamItem::File(p) => pairs.extend(params_from_file(p, fqn)?),
        }
    }
    // later values win, as in rcl
    let mut last: Vec<(String, serde_yaml::Value)> = Vec::new();
    for (n, v) in pairs {
        last.retain(|(m, _)| m != &n);
        last.push((n, v));
    }
    let mut out: Vec<OsString> = Vec::new();
    for (name, value) in last {
        if name == "use_sim_time" {
            // ros2-client's own parameter (declared on every node)
            continue;
        }
        let Some(arg) = settings(&cmd)
            .find(|a| param_name(a) == name)
            .or_else(|| settings(&cmd).find(|a| param_aliases(a).contains(&name)))
        else {
            let known: Vec<String> = settings(&cmd).map(param_name).collect();
            return Err(format!(
                "{fqn} has no parameter {name:?} (its parameters: {})",
                known.join(", ")
            ));
        };
        let flag = arg.get_long().map(|l| format!("--{l}"));
        let values: Vec<String> = match &value {
            serde_yaml::Value::Sequence(s) => s
                .iter()
                .map(|v| scalar_text(&name, v))
                .collect::<Result<_, _>>()?,
            v => vec![scalar_text(&name, v)?],
        };
        match arg.get_action() {
            clap::ArgAction::SetTrue | clap::ArgAction::SetFalse => {
                let serde_yaml::Value::Bool(b) = value else {
                    return Err(format!("parameter {name}: expected true or false"));
                };
                let on = matches!(arg.get_action(), clap::ArgAction::SetTrue) == b;
                if on {
                    out.extend(flag.map(OsString::from));
                }
            }
            clap::ArgAction::Append => {
                for v in values {
                    match &flag {
                        Some(f) => out.push(format!("{f}={v}").into()),
                        None => out.push(v.into()),
                    }
                }
            }
            _ => {
                // a list for a single value is comma-joined (a pose `[x, y, z, qx, qy,
                // qz, qw]` reads as the flag's `x,y,z,qx,qy,qz,qw`); the flag's parser
                // judges it
                let d = arg.get_value_delimiter().unwrap_or(',');
                let text = values.join(&d.to_string());
                match &flag {
                    Some(f) => out.push(format!("{f}={text}").into()),
                    None => out.push(text.into()),
                }
            }
        }
    }
    Ok(out)
}

/// What kind of ROS parameter a command-line value is, from its parser's type.
fn value_kind(arg: &clap::Arg) -> fn(&str) -> ParameterValue {
    use std::any::TypeId;
    let t = arg.get_value_parser().type_id();
    let is = |id: TypeId| t == id;
    if is(TypeId::of::<f64>()) || is(TypeId::of::<f32>()) {
        |s| {
            s.parse()
                .map(ParameterValue::Double)
                .unwrap_or(ParameterValue::String(s.into()))
        }
    } else if [
        TypeId::of::<u8>(),
        TypeId::of::<u16>(),
        TypeId::of::<u32>(),
        TypeId::of::<u64>(),
        TypeId::of::<usize>(),
        TypeId::of::<i32>(),
        TypeId::of::<i64>(),
    ]
    .into_iter()
    .any(is)
    {
        |s| {
            s.parse()
                .map(ParameterValue::Integer)
                .unwrap_or(ParameterValue::String(s.into()))
        }
    } else if is(TypeId::of::<bool>()) {
        |s| {
            s.parse()
                .map(ParameterValue::Boolean)
                .unwrap_or(ParameterValue::String(s.into()))
        }
    } else {
        |s| ParameterValue::String(s.into())
    }
}

/// Every setting of `cmd` as a ROS parameter, with its value in effect: a node's resolved
/// settings (`resolved`, `crate::settings`: a `--config` file with the flags on top), else
/// the value `matches` holds.
pub fn declared(
    cmd: &clap::Command,
    matches: &clap::ArgMatches,
    resolved: Option<&serde_json::Value>,
) -> Vec<Parameter> {
    let mut cmd = cmd.clone();
    cmd.build();
    let resolved = resolved.map(leaves).unwrap_or_default();
    let mut out = Vec::new();
    for arg in settings(&cmd) {
        let name = param_name(arg);
        let id = arg.get_id().as_str();
        if let Some((_, v)) = resolved.iter().find(|(k, _)| k == id) {
            out.push(Parameter {
                name,
                value: json_value(v),
            });
            continue;
        }
        let value = match arg.get_action() {
            clap::ArgAction::SetTrue | clap::ArgAction::SetFalse => matches
                .try_get_one::<bool>(id)
                .ok()
                .flatten()
                .map_or(ParameterValue::NotSet, |b| ParameterValue::Boolean(*b)),
            _ => {
                let kind = value_kind(arg);
                let raw: Vec<String> = matches
                    .try_get_raw(id)
                    .ok()
                    .flatten()
                    .map(|r| r.map(|v| v.to_string_lossy().into_owned()).collect())
                    .unwrap_or_default();
                let many = matches!(arg.get_action(), clap::ArgAction::Append)
                    || arg.get_value_delimiter().is_some();
                if raw.is_empty() {
                    ParameterValue::NotSet
                } else if many {
                    array(raw.iter().map(|s| kind(s)).collect())
                } else {
                    kind(&raw[0])
                }
            }
        };
        out.push(Parameter { name, value });
    }
    out
}

/// A settings value as a ROS parameter value (null: not set).
fn json_value(v: &serde_json::Value) -> ParameterValue {
    use serde_json::Value;
    match v {
        Value::Null => ParameterValue::NotSet,
        Value::Bool(b) => ParameterValue::Boolean(*b),
        Value::Number(n) => match n.as_i64() {
            Some(i) => ParameterValue::Integer(i),
            None => ParameterValue::Double(n.as_f64().unwrap_or(f64::NAN)),
        },
        Value::String(s) => ParameterValue::String(s.clone()),
        Value::Array(a) => array(a.iter().map(json_value).collect()),
        Value::Object(_) => ParameterValue::String(v.to_string()),
    }
}

/// An array parameter of one element type (strings when the types differ).
fn array(vals: Vec<ParameterValue>) -> ParameterValue {
    let all = |f: fn(&ParameterValue) -> bool| vals.iter().all(f);
    if all(|v| matches!(v, ParameterValue::Integer(_))) {
        ParameterValue::IntegerArray(
            vals.iter()
                .filter_map(|v| match v {
                    ParameterValue::Integer(i) => Some(*i),
                    _ => None,
                })
                .collect(),
        )
    } else if all(|v| matches!(v, ParameterValue::Double(_))) {
        ParameterValue::DoubleArray(
            vals.iter()
                .filter_map(|v| match v {
                    ParameterValue::Double(d) => Some(*d),
                    _ => None,
                })
                .collect(),
        )
    } else {
        ParameterValue::StringArray(
            vals.iter()
                .map(|v| match v {
                    ParameterValue::String(s) => s.clone(),
                    other => format!("{other:?}"),
                })
                .collect(),
        )
    }
}

/// The process's node settings as the graph sees them: set once at start by the command
/// line entry points, read by [`crate::ros::node`].
#[derive(Debug, Clone, Default)]
pub struct NodeParams {
    pub declared: Vec<Parameter>,
    pub ros: RosArgs,
}

static NODE_PARAMS: OnceLock<NodeParams> = OnceLock::new();

/// Installs the process's node parameters (the first call wins; later ones are ignored,
/// one node per process).
pub fn install(p: NodeParams) {
    let _ = NODE_PARAMS.set(p);
}

/// The installed node parameters (none: no settings declared, no remaps).
pub fn get() -> NodeParams {
    NODE_PARAMS.get().cloned().unwrap_or_default()
}

/// A topic's name after the command line's remaps.
pub fn remapped(full: &str) -> String {
    NODE_PARAMS
        .get()
        .and_then(|p| p.ros.remaps.iter().find(|(from, _)| from == full))
        .map_or_else(|| full.to_string(), |(_, to)| to.clone())
}

/// The reason a running node gives for refusing a parameter change.
pub const READ_ONLY_REASON: &str =
    "stitch4d node settings are read-only while the node runs; restart it with \
     --ros-args -p NAME:=VALUE";

/// A parameter validator as NodeOptions takes it.
pub type Validator = Box<dyn Fn(&str, &ParameterValue) -> Result<(), String> + Send + Sync>;

/// A validator for NodeOptions: accepts the declared values (while `started` is false),
/// refuses every later change with [`READ_ONLY_REASON`].
pub fn read_only_validator(started: Arc<AtomicBool>) -> Validator {
    Box::new(move |name, _| {
        if started.load(Ordering::SeqCst) {
            Err(format!("{name}: {READ_ONLY_REASON}"))
        } else {
            Ok(())
        }
    })
}

/// The fully qualified name of a node whose own name is `base` (in `/stitch4d`), after
/// `-r __node:=…` and `-r __ns:=…`.
pub fn fqn(base: &str, ros: &RosArgs) -> String {
    let ns = ros.namespace.as_deref().unwrap_or("/stitch4d");
    let name = ros.node_name.as_deref().unwrap_or(base);
    format!("{}/{name}", ns.trim_end_matches('/'))
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::{CommandFactory, FromArgMatches};

    #[test]
    fn node_names_follow_the_remaps() {
        let (_, ros) = split_ros_args(os(&["x"])).unwrap();
        assert_eq!(fqn("recon", &ros), "/stitch4d/recon");
        let (_, ros) = split_ros_args(os(&[
            "x",
            "--ros-args",
            "-r",
            "__ns:=/city/",
            "-r",
            "__node:=r2",
            "-p",
            "name:=cam7",
        ]))
        .unwrap();
        assert_eq!(fqn("recon", &ros), "/city/r2");
        assert_eq!(ros.param_text("name").as_deref(), Some("cam7"));
        assert_eq!(ros.param_text("rate"), None);
    }

    fn os(v: &[&str]) -> Vec<OsString> {
        v.iter().map(OsString::from).collect()
    }

    #[derive(clap::Parser, Debug)]
    struct Demo {
        /// A positional path.
        bag: Option<std::path::PathBuf>,
        #[arg(long, default_value_t = 10.0)]
        rate: f64,
        #[arg(long, default_value_t = 16)]
        render_queue: usize,
        #[arg(long)]
        window: Option<f64>,
        #[arg(long, value_delimiter = ',')]
        cameras: Vec<String>,
        #[arg(long)]
        interface: Vec<String>,
        #[arg(long)]
        compressed: bool,
    }

    #[test]
    fn ros_args_are_split_from_the_command_line() {
        let (plain, ros) = split_ros_args(os(&[
            "x",
            "--rate",
            "2",
            "--ros-args",
            "-p",
            "render_queue:=4",
            "-r",
            "__node:=front",
            "-r",
            "__ns:=/city",
            "-r",
            "/cam0/image_raw:=/front/image",
            "--log-level",
            "debug",
            "--",
            "b.mcap",
        ]))
        .unwrap();
        assert_eq!(plain, os(&["x", "--rate", "2", "b.mcap"]));
        assert_eq!(
            ros.items,
            vec![ParamItem::One(
                "render_queue".into(),
                serde_yaml::Value::Number(4.into())
            )]
        );
        assert_eq!(ros.node_name.as_deref(), Some("front"));
        assert_eq!(ros.namespace.as_deref(), Some("/city"));
        assert_eq!(
            ros.remaps,
            vec![("/cam0/image_raw".into(), "/front/image".into())]
        );
        assert_eq!(ros.ignored, ["--log-level debug"]);
        for (bad, want) in [
            (vec!["x", "--ros-args", "-p", "rate"], "NAME:=VALUE"),
            (vec!["x", "--ros-args", "-p"], "needs a value"),
            (vec!["x", "--ros-args", "--bogus"], "not supported"),
            (
                vec!["x", "--ros-args", "-r", "__ns:=city"],
                "must start with /",
            ),
            (vec!["x", "--ros-args", "-r", "a:=b"], "full names"),
            (vec!["x", "--ros-args", "-p", "rate:=[1,"], "rate:=[1,"),
        ] {
            let e = split_ros_args(os(&bad)).unwrap_err();
            assert!(e.contains(want), "{bad:?}: {e}");
        }
    }

    #[test]
    fn parameters_become_the_commands_own_flags() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("p.yaml");
        std::fs::write(
            &file,
            "/**:\n  ros__parameters:\n    rate: 5.0\n    window: 3\n\
             /other/node:\n  ros__parameters:\n    rate: 99.0\n\
             /stitch4d/rec*:\n  ros__parameters:\n    cameras: [a, b]\n    interface: [127.0.0.1, 10.0.0.2]\n",
        )
        .unwrap();
        let f = file.display().to_string();
        let cmd = Demo::command();
        let run = |extra: &[&str]| -> Result<clap::ArgMatches, String> {
            let mut argv = vec!["demo"];
            argv.extend_from_slice(extra);
            let (mut plain, ros) = split_ros_args(os(&argv))?;
            plain.extend(to_cli_args(&cmd, &fqn("recon", &ros), &ros)?);
            cmd.clone()
                .try_get_matches_from(plain)
                .map_err(|e| e.to_string())
        };
        let m = run(&[
            "--ros-args",
            "--params-file",
            &f,
            "-p",
            "rate:=2.5",
            "-p",
            "compressed:=true",
            "-p",
            "bag:=x.mcap",
        ])
        .unwrap();
        let d = Demo::from_arg_matches(&m).unwrap();
        assert_eq!(d.rate, 2.5, "-p after the file wins");
        assert_eq!(d.window, Some(3.0));
        assert_eq!(d.cameras, ["a", "b"]);
        assert_eq!(d.interface, ["127.0.0.1", "10.0.0.2"]);
        assert!(d.compressed);
        assert_eq!(d.bag.as_deref(), Some(std::path::Path::new("x.mcap")));
        // the command's own validation and an unknown parameter, each named
        let e = run(&["--ros-args", "-p", "render_queue:=-1"]).unwrap_err();
        assert!(e.contains("render-queue") && e.contains("-1"), "{e}");
        let e = run(&["--ros-args", "-p", "rte:=1"]).unwrap_err();
        assert!(e.contains("\"rte\"") && e.contains("render_queue"), "{e}");
        let e = run(&["--ros-args", "-p", "compressed:=3"]).unwrap_err();
        assert!(e.contains("true or false"), "{e}");
        let e = run(&["--ros-args", "--params-file", "/nonexistent.yaml"]).unwrap_err();
        assert!(e.contains("/nonexistent.yaml"), "{e}");
    }

    #[test]
    fn the_declared_parameters_are_the_values_in_effect() {
        let cmd = Demo::command();
        let m = cmd
            .clone()
            .try_get_matches_from([
                "demo",
                "--rate",
                "2",
                "--cameras",
                "a,b",
                "--interface",
                "127.0.0.1",
            ])
            .unwrap();
        let p = declared(&cmd, &m, None);
        let get = |n: &str| p.iter().find(|x| x.name == n).map(|x| x.value.clone());
        assert_eq!(get("rate"), Some(ParameterValue::Double(2.0)));
        assert_eq!(
            get("render_queue"),
            Some(ParameterValue::Integer(16)),
            "the default"
        );
        assert_eq!(get("window"), Some(ParameterValue::NotSet));
        assert_eq!(get("bag"), Some(ParameterValue::NotSet));
        assert_eq!(
            get("cameras"),
            Some(ParameterValue::StringArray(vec!["a".into(), "b".into()]))
        );
        assert_eq!(
            get("interface"),
            Some(ParameterValue::StringArray(vec!["127.0.0.1".into()]))
        );
        assert_eq!(get("compressed"), Some(ParameterValue::Boolean(false)));
        assert_eq!(get("help"), None);
    }

    #[test]
    fn parameter_file_keys_match_like_rcl() {
        let fqn = "/stitch4d/ingest_cam0";
        for (key, want) in [
            ("/**", true),
            ("**", true),
            ("/stitch4d/ingest_cam0", true),
            ("/stitch4d/ingest_*", true),
            ("/**/ingest_cam0", true),
            ("ingest_cam0", true),
            ("/stitch4d/ingest_cam1", false),
            ("/ingest_cam0", false),
            ("/*/recon", false),
            ("recon", false),
        ] {
            assert_eq!(key_matches(key, fqn), want, "{key}");
        }
    }

    #[test]
    fn a_running_node_refuses_changes() {
        let started = Arc::new(AtomicBool::new(false));
        let v = read_only_validator(started.clone());
        assert!(v("rate", &ParameterValue::Double(1.0)).is_ok());
        started.store(true, Ordering::SeqCst);
        let e = v("rate", &ParameterValue::Double(1.0)).unwrap_err();
        assert!(e.contains("rate") && e.contains("read-only"), "{e}");
    }
}
