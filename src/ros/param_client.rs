//! `heapflow param get|set NODE NAME [VALUE]`: a ROS 2 parameter client (the service
//! request framing of rmw_fastrtps, ros2-client's mapping), so one heapflow process can
//! read and change another's parameters as `ros2 param` would.

use super::spawn_spinner;
use anyhow::{Result, bail};
use ros2_client::parameters::raw;
use ros2_client::qos::History;
use ros2_client::rcl_interfaces::{
    GetParametersRequest, GetParametersResponse, SetParametersRequest, SetParametersResponse,
};
use ros2_client::service::Client;
use ros2_client::{
    Context, Message, Name, Node, NodeName, NodeOptions, Parameter, ParameterValue, QosProfile,
    ServiceMapping, ServiceTypeName,
};
use std::time::{Duration, Instant};

fn qos() -> QosProfile {
    QosProfile::publisher_default().history(History::KeepLast { depth: 1 })
}

fn client<Req: Message + Clone + 'static, Resp: Message + 'static>(
    node: &mut Node,
    target: &str,
    service: &str,
    ty: &str,
) -> Result<Client<Req, Resp>> {
    let target = format!("/{}", target.trim_start_matches('/'));
    let name =
        Name::new(&target, service).map_err(|e| anyhow::anyhow!("{target}/{service}: {e:?}"))?;
    Ok(node.create_client::<Req, Resp>(
        ServiceMapping::Enhanced,
        &name,
        &ServiceTypeName::new("rcl_interfaces", ty),
        qos(),
        qos(),
    )?)
}

/// Sends `req` once the service is there and waits for the reply, up to `timeout`.
fn call<Req: Message + 'static, Resp: Message + 'static>(
    node: &Node,
    c: &Client<Req, Resp>,
    req: Req,
    timeout: Duration,
) -> Result<Resp> {
    let t0 = Instant::now();
    futures::executor::block_on(async {
        futures::select! {
            _ = futures::FutureExt::fuse(c.wait_for_service(node)) => {},
            _ = futures::FutureExt::fuse(sleep(timeout)) => {},
        }
    });
    let id = c
        .send_request(req)
        .map_err(|e| anyhow::anyhow!("sending the request: {e:?}"))?;
    while t0.elapsed() < timeout {
        let got = c.receive_response().map_err(|e| anyhow::anyhow!("{e:?}"))?;
        if let Some((rid, resp)) = got
            && rid == id
        {
            return Ok(resp);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    bail!("no reply within {timeout:?} (is the node running on this ROS_DOMAIN_ID?)")
}

async fn sleep(d: Duration) {
    let (tx, rx) = futures::channel::oneshot::channel::<()>();
    std::thread::spawn(move || {
        std::thread::sleep(d);
        let _ = tx.send(());
    });
    let _ = rx.await;
}

/// Parses a command-line value as the type the parameter has now (so `100` sets a
/// double parameter to 100.0); a parameter that is not set is parsed as
/// [`parse_value`] does.
pub fn parse_as(current: &ParameterValue, text: &str) -> Result<ParameterValue> {
    Ok(match current {
        ParameterValue::Double(_) => ParameterValue::Double(
            text.parse()
                .map_err(|_| anyhow::anyhow!("{text:?} is not a number"))?,
        ),
        ParameterValue::Integer(_) => ParameterValue::Integer(
            text.parse()
                .map_err(|_| anyhow::anyhow!("{text:?} is not an integer"))?,
        ),
        ParameterValue::Boolean(_) => match text {
            "true" | "True" => ParameterValue::Boolean(true),
            "false" | "False" => ParameterValue::Boolean(false),
            _ => bail!("{text:?} is not true or false"),
        },
        ParameterValue::String(_) => ParameterValue::String(text.to_string()),
        _ => parse_value(text),
    })
}

/// Parses a command-line value as ROS 2 does for `ros2 param set`: true/false, an
/// integer, a number, otherwise a string.
pub fn parse_value(text: &str) -> ParameterValue {
    match text {
        "true" | "True" => ParameterValue::Boolean(true),
        "false" | "False" => ParameterValue::Boolean(false),
        t => t
            .parse::<i64>()
            .map(ParameterValue::Integer)
            .or_else(|_| t.parse::<f64>().map(ParameterValue::Double))
            .unwrap_or_else(|_| ParameterValue::String(t.to_string())),
    }
}

/// A parameter client: a small node of its own that calls other nodes' services.
pub struct ParamClient {
    node: Node,
    spinner: Option<std::thread::JoinHandle<()>>,
}

impl ParamClient {
    /// Creates the client's node on `ctx`.
    pub fn new(ctx: &Context) -> Result<ParamClient> {
        let name = format!("heapflow_param_{}", std::process::id());
        let mut node = ctx.new_node(
            NodeName::new("/", &name).map_err(|e| anyhow::anyhow!("{e:?}"))?,
            NodeOptions::new().start_parameter_services(false),
        )?;
        let spinner = Some(spawn_spinner(&mut node)?);
        Ok(ParamClient { node, spinner })
    }

    /// Sets `name` on `target`; Ok(Err(reason)) when the node refused it.
    pub fn set(
        &mut self,
        target: &str,
        name: &str,
        value: ParameterValue,
        timeout: Duration,
    ) -> Result<Result<(), String>> {
        let c = client::<SetParametersRequest, SetParametersResponse>(
            &mut self.node,
            target,
            "set_parameters",
            "SetParameters",
        )?;
        let req = SetParametersRequest {
            parameter: vec![raw::Parameter::from(Parameter {
                name: name.to_string(),
                value,
            })],
        };
        let resp = call(&self.node, &c, req, timeout)?;
        match resp.results.first() {
            Some(r) if r.successful => Ok(Ok(())),
            Some(r) => Ok(Err(r.reason.clone())),
            None => bail!("the node answered with no result"),
        }
    }

    /// Reads `name` from `target`.
    pub fn get(&mut self, target: &str, name: &str, timeout: Duration) -> Result<ParameterValue> {
        let c = client::<GetParametersRequest, GetParametersResponse>(
            &mut self.node,
            target,
            "get_parameters",
            "GetParameters",
        )?;
        let resp = call(
            &self.node,
            &c,
            GetParametersRequest {
                names: vec![name.to_string()],
            },
            timeout,
        )?;
        match resp.values.into_iter().next() {
            Some(v) => Ok(ParameterValue::from(v)),
            None => bail!("the node returned no value for {name}"),
        }
    }
}

impl Drop for ParamClient {
    fn drop(&mut self) {
        self.node.stop_spinner();
        if let Some(h) = self.spinner.take() {
            let _ = h.join();
        }
    }
}
