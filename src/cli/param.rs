//! `stitch4d param list|get|set NODE …`: a node's ROS 2 parameters over its parameter
//! services (`rcl_interfaces`), like `ros2 param`, for hosts without a ROS 2 install.

use std::sync::mpsc;
use std::time::Duration;

use ros2_client::rcl_interfaces::{
    GetParametersRequest, GetParametersResponse, ListParametersRequest, ListParametersResponse,
    SetParametersRequest, SetParametersResponse,
};
use ros2_client::{
    Message, Name, Node, Parameter, ParameterValue, ServiceMapping, ServiceTypeName,
};

use crate::ros;

/// Lists, reads or sets a running node's ROS 2 parameters (its settings).
///
/// Every stitch4d node declares its command-line settings as read-only parameters (see
/// `stitch4d recon --help`; `--ros-args -p NAME:=VALUE` sets them at start), so `set`
/// shows the reason a running node gives for refusing. Values are YAML, as for
/// `ros2 param set`.
///
///   stitch4d param list /stitch4d/recon
///   stitch4d param get /stitch4d/recon render_queue profile
///   stitch4d param set /stitch4d/recon render_queue 8
#[derive(clap::Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct Args {
    #[command(subcommand)]
    pub action: Action,
    #[command(flatten)]
    pub dds: crate::ros::DdsConfig,
    /// Seconds to wait for the node's services and for each reply.
    #[arg(long, default_value_t = 10.0)]
    pub timeout: f64,
}

#[derive(clap::Subcommand, Debug)]
pub enum Action {
    /// The names of the node's parameters.
    List { node: String },
    /// Values of the named parameters.
    Get {
        node: String,
        #[arg(required = true)]
        names: Vec<String>,
    },
    /// Sets one parameter (exit status 1 when the node refuses).
    Set {
        node: String,
        name: String,
        value: String,
    },
}

/// A parameter value as `ros2 param get` prints it.
pub fn show(v: &ParameterValue) -> String {
    fn list<T: std::fmt::Display>(v: &[T]) -> String {
        let items: Vec<String> = v.iter().map(|x| x.to_string()).collect();
        format!("[{}]", items.join(", "))
    }
    match v {
        ParameterValue::NotSet => "not set".into(),
        ParameterValue::Boolean(b) => b.to_string(),
        ParameterValue::Integer(i) => i.to_string(),
        ParameterValue::Double(d) => format!("{d:?}"),
        ParameterValue::String(s) => s.clone(),
        ParameterValue::ByteArray(b) => list(b),
        ParameterValue::BooleanArray(b) => list(b),
        ParameterValue::IntegerArray(i) => list(i),
        ParameterValue::DoubleArray(d) => list(d),
        ParameterValue::StringArray(s) => list(s),
    }
}

/// A YAML value as a parameter value (`ros2 param set` rules).
pub fn parse_value(text: &str) -> Result<ParameterValue, String> {
    let v: serde_yaml::Value = serde_yaml::from_str(text).map_err(|e| format!("{text:?}: {e}"))?;
    let scalar = |v: &serde_yaml::Value| -> Result<ParameterValue, String> {
        Ok(match v {
            serde_yaml::Value::Bool(b) => ParameterValue::Boolean(*b),
            serde_yaml::Value::Number(n) if n.is_i64() => {
                ParameterValue::Integer(n.as_i64().unwrap_or_default())
            }
            serde_yaml::Value::Number(n) => ParameterValue::Double(n.as_f64().unwrap_or(f64::NAN)),
            serde_yaml::Value::String(s) => ParameterValue::String(s.clone()),
            other => return Err(format!("{text:?}: {other:?} is not a parameter value")),
        })
    };
    match &v {
        serde_yaml::Value::Sequence(items) => {
            let vals: Vec<ParameterValue> = items.iter().map(scalar).collect::<Result<_, _>>()?;
            let strings = || {
                vals.iter()
                    .map(|v| match v {
                        ParameterValue::String(s) => Ok(s.clone()),
                        _ => Err(()),
                    })
                    .collect::<Result<Vec<_>, _>>()
            };
            let ints = || {
                vals.iter()
                    .map(|v| match v {
                        ParameterValue::Integer(i) => Ok(*i),
                        _ => Err(()),
                    })
                    .collect::<Result<Vec<_>, _>>()
            };
            let doubles = || {
                vals.iter()
                    .map(|v| match v {
                        ParameterValue::Double(d) => Ok(*d),
                        ParameterValue::Integer(i) => Ok(*i as f64),
                        _ => Err(()),
                    })
                    .collect::<Result<Vec<_>, _>>()
            };
            if let Ok(i) = ints() {
                Ok(ParameterValue::IntegerArray(i))
            } else if let Ok(d) = doubles() {
                Ok(ParameterValue::DoubleArray(d))
            } else if let Ok(s) = strings() {
                Ok(ParameterValue::StringArray(s))
            } else {
                Err(format!("{text:?}: array elements must share one type"))
            }
        }
        v => scalar(v),
    }
}

/// One service call with a deadline (the spinner runs on its own thread; the call on
/// another, so a node that never answers cannot hang the command).
fn call<Req, Resp>(
    node: &mut Node,
    target: &str,
    service: &str,
    ty: &str,
    req: Req,
    timeout: Duration,
) -> anyhow::Result<Resp>
where
    Req: Message + Clone + Send + Sync + 'static,
    Resp: Message + Clone + Send + Sync + 'static,
{
    let qos = ros::reliable_qos(1);
    let name =
        Name::new(target, service).map_err(|e| anyhow::anyhow!("node name {target:?}: {e:?}"))?;
    let client = node
        .create_client::<Req, Resp>(
            ServiceMapping::Enhanced,
            &name,
            &ServiceTypeName::new("rcl_interfaces", ty),
            qos.clone(),
            qos,
        )
        .map_err(|e| anyhow::anyhow!("client of {target}/{service}: {e:?}"))?;
    // Requests sent before the node's service reader has matched ours are lost, and so
    // can be the first reply right after matching (DDS discovery: a late-matched reader
    // misses what was written before it matched): send again
    // every 2 s until a reply comes or the deadline passes. Each call waits on a thread
    // of its own, so a node that never answers cannot hang the command.
    let client = std::sync::Arc::new(client);
    let (tx, rx) = mpsc::channel();
    let deadline = std::time::Instant::now() + timeout;
    let mut attempts = 0;
    while std::time::Instant::now() < deadline {
        attempts += 1;
        let (c, tx, req) = (client.clone(), tx.clone(), req.clone());
        std::thread::spawn(move || {
            let r = futures::executor::block_on(c.async_call_service(req));
            let _ = tx.send(r.map_err(|e| format!("{e:?}")));
        });
        let wait = deadline
            .saturating_duration_since(std::time::Instant::now())
            .min(Duration::from_secs(2));
        match rx.recv_timeout(wait) {
            Ok(Ok(resp)) => return Ok(resp),
            Ok(Err(e)) => tracing::debug!("{target}/{service}: {e}"),
            Err(_) => tracing::debug!("{target}/{service}: no reply yet"),
        }
    }
    anyhow::bail!(
        "{target}/{service}: no reply within {timeout:?} ({attempts} requests): is the node \
         running, on the same DDS domain and interfaces?"
    )
}

pub fn run(a: Args) -> anyhow::Result<()> {
    if !(a.timeout.is_finite() && a.timeout > 0.0) {
        anyhow::bail!("--timeout {} must be > 0", a.timeout);
    }
    let timeout = Duration::from_secs_f64(a.timeout);
    let ctx = ros::context(&a.dds)?;
    let mut node = ros::node(&ctx, "param")?;
    match a.action {
        Action::List { node: target } => {
            let r: ListParametersResponse = call(
                &mut node,
                &target,
                "list_parameters",
                "ListParameters",
                ListParametersRequest {
                    prefixes: vec![],
                    depth: 0,
                },
                timeout,
            )?;
            let mut names = r.result.names;
            names.sort();
            for n in names {
                println!("{n}");
            }
        }
        Action::Get {
            node: target,
            names,
        } => {
            let r: GetParametersResponse = call(
                &mut node,
                &target,
                "get_parameters",
                "GetParameters",
                GetParametersRequest {
                    names: names.clone(),
                },
                timeout,
            )?;
            if r.values.len() != names.len() {
                anyhow::bail!(
                    "{target} answered {} values for {} names",
                    r.values.len(),
                    names.len()
                );
            }
            for (n, v) in names.iter().zip(r.values) {
                println!("{n}: {}", show(&ParameterValue::from(v)));
            }
        }
        Action::Set {
            node: target,
            name,
            value,
        } => {
            let value = parse_value(&value).map_err(anyhow::Error::msg)?;
            let r: SetParametersResponse = call(
                &mut node,
                &target,
                "set_parameters",
                "SetParameters",
                SetParametersRequest {
                    parameter: vec![Parameter {
                        name: name.clone(),
                        value,
                    }
                    .into()],
                },
                timeout,
            )?;
            let Some(res) = r.results.first() else {
                anyhow::bail!("{target} sent no result for {name}");
            };
            if !res.successful {
                anyhow::bail!("{target} refused {name}: {}", res.reason);
            }
            println!("{name} set");
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_read_and_print_like_ros2_param() {
        assert_eq!(parse_value("8").unwrap(), ParameterValue::Integer(8));
        assert_eq!(parse_value("2.5").unwrap(), ParameterValue::Double(2.5));
        assert_eq!(parse_value("true").unwrap(), ParameterValue::Boolean(true));
        assert_eq!(
            parse_value("ci").unwrap(),
            ParameterValue::String("ci".into())
        );
        assert_eq!(
            parse_value("[1, 2.5]").unwrap(),
            ParameterValue::DoubleArray(vec![1.0, 2.5])
        );
        assert_eq!(
            parse_value("[a, b]").unwrap(),
            ParameterValue::StringArray(vec!["a".into(), "b".into()])
        );
        assert!(parse_value("[a, 1]").is_err());
        assert!(parse_value("{a: 1}").is_err());
        assert_eq!(show(&ParameterValue::Double(2.0)), "2.0");
        assert_eq!(show(&ParameterValue::NotSet), "not set");
        assert_eq!(
            show(&ParameterValue::StringArray(vec!["a".into(), "b".into()])),
            "[a, b]"
        );
    }
}
