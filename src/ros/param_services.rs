//! A node's ROS 2 parameter services (get, get types, set, set atomically, list,
//! describe), answered on a thread of their own for clients of either common RMW, from
//! the node's own parameter store (so validation and `/parameter_events` are
//! ros2-client's) and with the node's own descriptors (unit, range, read-only), which
//! ros2-client's built-in services cannot give: nodes that use this module start with
//! `start_parameter_services(false)`.
//!
//! Two request framings share the `rq/<node>/<service>Request` topics. rmw_fastrtps's
//! (the request id travels as the RTPS related-sample-identity) is served through
//! ros2-client's `Server` with the Enhanced mapping. rmw_cyclonedds instead puts a
//! 16-byte request header (cdds_request_header_t: the client's 64-bit writer guid and
//! a 64-bit sequence number) in front of the request body and expects it back in front
//! of the reply body on `rr/...Reply`; plain readers decode only requests of that shape
//! (a request of the other framing does not decode as one: its body would have to be
//! read as a header first), and the reverse holds for the Enhanced servers.

use crate::scene::{ParamDescriptor, ParamKind, ParamRange};
use anyhow::{Context as _, Result};
use futures::{FutureExt as _, StreamExt as _};
use ros2_client::builtin_topics::parameter_services;
use ros2_client::parameters::raw;
use ros2_client::qos::History as RosHistory;
use ros2_client::rcl_interfaces as rcl;
use ros2_client::service::Server;
use ros2_client::{Context, Name, Node, Parameter, ParameterValue, QosProfile, ServiceMapping};
use rustdds::no_key::{DataReader, DataWriter};
use rustdds::policy::{Durability, History, Reliability};
use rustdds::{
    CDRDeserializerAdapter, CDRSerializerAdapter, QosPolicyBuilder, RTPSEntity as _, TopicKind,
};
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::thread::JoinHandle;

/// rmw_cyclonedds's request header.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq)]
struct CddsHeader {
    guid: u64,
    seq: i64,
}

#[derive(Debug, Deserialize)]
struct SetRequest {
    header: CddsHeader,
    parameters: Vec<raw::Parameter>,
}

#[derive(Debug, Serialize)]
struct SetResponse {
    header: CddsHeader,
    results: Vec<raw::SetParametersResult>,
}

#[derive(Debug, Deserialize)]
struct GetRequest {
    header: CddsHeader,
    names: Vec<String>,
}

#[derive(Debug, Serialize)]
struct GetResponse {
    header: CddsHeader,
    values: Vec<raw::ParameterValue>,
}

#[derive(Debug, Deserialize)]
struct ListRequest {
    header: CddsHeader,
    prefixes: Vec<String>,
    depth: u64,
}

#[derive(Debug, Deserialize)]
struct DescribeRequest {
    header: CddsHeader,
    names: Vec<String>,
}

#[derive(Debug, Serialize)]
struct DescribeResponse {
    header: CddsHeader,
    descriptors: Vec<raw::ParameterDescriptor>,
}

#[derive(Debug, Deserialize)]
struct TypesRequest {
    header: CddsHeader,
    names: Vec<String>,
}

#[derive(Debug, Serialize)]
struct TypesResponse {
    header: CddsHeader,
    types: Vec<u8>,
}

#[derive(Debug, Serialize)]
struct ListResponse {
    header: CddsHeader,
    result: rcl::ListParametersResult,
}

type Reader<T> = DataReader<T, CDRDeserializerAdapter<T>>;
type Writer<T> = DataWriter<T, CDRSerializerAdapter<T>>;

/// What a parameter is, for its ROS 2 descriptor: from the scene table for the
/// simulation's keys, from the analysis node's own table for its keys.
#[derive(Clone, Debug)]
pub struct ParamSpec {
    /// One line.
    pub description: &'static str,
    /// Physical unit; empty for dimensionless values.
    pub unit: &'static str,
    /// The default, as the docs write it.
    pub default: String,
    pub kind: ParamKind,
    /// Accepted values of a number.
    pub range: ParamRange,
    /// The values a string accepts; empty: any (or those its own rule checks).
    pub allowed: &'static [&'static str],
    /// May change while the node runs; `read_only` otherwise.
    pub live: bool,
    /// Why it may not change while the node runs (with `live` false).
    pub fixed_because: &'static str,
}

impl From<&ParamDescriptor> for ParamSpec {
    fn from(p: &ParamDescriptor) -> ParamSpec {
        ParamSpec {
            description: p.description,
            unit: p.unit,
            default: p.default.to_string(),
            kind: p.kind,
            range: p.range,
            allowed: p.allowed,
            live: p.live,
            fixed_because: "fixed while the simulation runs",
        }
    }
}

/// The parameters ROS 2 itself declares on every node.
fn ros_own(name: &str) -> Option<ParamSpec> {
    (name == "use_sim_time").then(|| ParamSpec {
        description: "take the node's time from /clock (ROS 2's own parameter)",
        unit: "",
        default: "false".into(),
        kind: ParamKind::Bool,
        range: ParamRange::ANY,
        allowed: &[],
        live: true,
        fixed_because: "",
    })
}

/// The scene key `name`'s spec ([`crate::scene::descriptor`]).
pub fn scene_spec(name: &str) -> Option<ParamSpec> {
    crate::scene::descriptor(name).map(ParamSpec::from)
}

/// The ROS 2 parameter type (rcl_interfaces/msg/ParameterType) of a value.
fn type_of(v: &ParameterValue) -> u8 {
    v.to_parameter_type() as u8
}

/// The descriptor of parameter `name`, whose value is `v` (`None`: the node has no
/// such parameter) and whose spec is `spec`.
pub fn descriptor(
    name: &str,
    v: Option<&ParameterValue>,
    spec: Option<ParamSpec>,
) -> raw::ParameterDescriptor {
    use std::ops::Bound;
    let mut d = raw::ParameterDescriptor {
        name: name.to_string(),
        r#type: v.map_or(0, type_of),
        description: String::new(),
        additional_constraints: String::new(),
        read_only: false,
        dynamic_typing: false,
        floating_point_range: Vec::new(),
        integer_range: Vec::new(),
    };
    let Some(p) = spec.or_else(|| ros_own(name)).filter(|_| v.is_some()) else {
        if v.is_none() {
            d.description = "no such parameter".into();
        }
        return d;
    };
    let unit = if p.unit.is_empty() {
        String::new()
    } else {
        format!(" [{}]", p.unit)
    };
    d.description = format!("{}{unit}; default {}", p.description, p.default);
    d.read_only = !p.live;
    let mut constraints = Vec::new();
    if !p.range.is_unbounded() {
        constraints.push(format!("range {}", p.range));
    }
    if !p.allowed.is_empty() {
        constraints.push(format!("one of {}", p.allowed.join(", ")));
    }
    if !p.live {
        constraints.push(p.fixed_because.to_string());
    }
    d.additional_constraints = constraints.join("; ");
    // ROS 2 ranges are closed at both ends; open or half-open ones stay in the text,
    // except an integer's missing upper end, which is the type's own.
    let max = match (p.kind, p.range.max) {
        (ParamKind::Integer, Bound::Unbounded) => Bound::Included(i64::MAX as f64),
        (_, m) => m,
    };
    if let (Bound::Included(lo), Bound::Included(hi)) = (p.range.min, max) {
        match p.kind {
            ParamKind::Integer => d.integer_range.push(raw::IntegerRange {
                from_value: lo as i64,
                to_value: hi as i64,
                step: 0,
            }),
            ParamKind::Double => d.floating_point_range.push(raw::FloatingPointRange {
                from_value: lo,
                to_value: hi,
                step: 0.0,
            }),
            _ => {}
        }
    }
    d
}

/// A node's parameter validator, shared with ros2-client's store.
pub type ParamCheck = Arc<dyn Fn(&str, &ParameterValue) -> Result<(), String> + Send + Sync>;

/// How a node describes and checks its parameters.
pub struct ParamHooks {
    /// The spec of one of the node's parameters.
    pub spec: fn(&str) -> Option<ParamSpec>,
    /// Checks a value without applying it (`set_parameters_atomically` checks every
    /// value before it sets any): the node's parameter validator.
    pub check: ParamCheck,
}

type Srv<Q, P> = Server<Q, P>;

/// The rmw_fastrtps-framed services (ros2-client's Enhanced mapping).
struct Enhanced {
    get: Srv<rcl::GetParametersRequest, rcl::GetParametersResponse>,
    types: Srv<rcl::GetParameterTypesRequest, rcl::GetParameterTypesResponse>,
    set: Srv<rcl::SetParametersRequest, rcl::SetParametersResponse>,
    atomic: Srv<rcl::SetParametersRequest, rcl::SetParametersAtomicallyResponse>,
    list: Srv<rcl::ListParametersRequest, rcl::ListParametersResponse>,
    describe: Srv<rcl::DescribeParametersRequest, rcl::DescribeParametersResponse>,
}

/// The rmw_cyclonedds-framed services.
struct Cyclone {
    set_req: Reader<SetRequest>,
    set_rep: Writer<SetResponse>,
    get_req: Reader<GetRequest>,
    get_rep: Writer<GetResponse>,
    list_req: Reader<ListRequest>,
    list_rep: Writer<ListResponse>,
    describe_req: Reader<DescribeRequest>,
    describe_rep: Writer<DescribeResponse>,
    types_req: Reader<TypesRequest>,
    types_rep: Writer<TypesResponse>,
}

/// A node's parameter services, created with the node, then [`ParamServices::spawn`]ed.
pub struct ParamServices {
    enhanced: Enhanced,
    cyclone: Cyclone,
    hooks: ParamHooks,
}

/// The thread answering a node's parameter requests; stopped when dropped.
pub struct ParamThread {
    stop: Option<futures::channel::oneshot::Sender<()>>,
    thread: Option<JoinHandle<()>>,
}

impl Drop for ParamThread {
    fn drop(&mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// rmw's default service QoS: reliable, volatile, the last 10.
fn service_qos() -> QosProfile {
    QosProfile::publisher_default().history(RosHistory::KeepLast { depth: 10 })
}

impl ParamServices {
    /// The services of `node` (named `node_name` on `ctx`, which made it).
    pub fn new(
        ctx: &Context,
        node: &mut Node,
        node_name: &str,
        hooks: ParamHooks,
    ) -> Result<ParamServices> {
        let fq = format!("/{}", node_name.trim_start_matches('/'));
        macro_rules! server {
            ($service:literal, $ty:literal) => {
                node.create_server(
                    ServiceMapping::Enhanced,
                    &Name::new(&fq, $service).map_err(|e| anyhow::anyhow!("{e:?}"))?,
                    &parameter_services::service_type($ty),
                    service_qos(),
                    service_qos(),
                )
                .with_context(|| format!("creating the {} service", $service))?
            };
        }
        let enhanced = Enhanced {
            get: server!("get_parameters", "GetParameters"),
            types: server!("get_parameter_types", "GetParameterTypes"),
            set: server!("set_parameters", "SetParameters"),
            atomic: server!("set_parameters_atomically", "SetParametersAtomically"),
            list: server!("list_parameters", "ListParameters"),
            describe: server!("describe_parameters", "DescribeParameters"),
        };
        Ok(ParamServices {
            enhanced,
            cyclone: Cyclone::new(ctx, node_name.trim_start_matches('/'))?,
            hooks,
        })
    }

    /// Answers requests on a thread of its own until the returned handle is dropped.
    pub fn spawn(self, node: Arc<Node>) -> Result<ParamThread> {
        let (tx, rx) = futures::channel::oneshot::channel();
        let thread = std::thread::Builder::new()
            .name("ros-params".into())
            .spawn(move || futures::executor::block_on(self.serve(&node, rx)))?;
        Ok(ParamThread {
            stop: Some(tx),
            thread: Some(thread),
        })
    }

    async fn serve(self, node: &Node, stop: futures::channel::oneshot::Receiver<()>) {
        let ParamServices {
            enhanced: e,
            cyclone: c,
            hooks,
        } = self;
        let h = Handler {
            node,
            hooks: &hooks,
        };
        let mut stop = stop.fuse();
        let mut get = Box::pin(e.get.receive_request_stream());
        let mut types = Box::pin(e.types.receive_request_stream());
        let mut set = Box::pin(e.set.receive_request_stream());
        let mut atomic = Box::pin(e.atomic.receive_request_stream());
        let mut list = Box::pin(e.list.receive_request_stream());
        let mut describe = Box::pin(e.describe.receive_request_stream());
        let mut c_get = Box::pin(c.get_req.async_sample_stream());
        let mut c_types = Box::pin(c.types_req.async_sample_stream());
        let mut c_set = Box::pin(c.set_req.async_sample_stream());
        let mut c_list = Box::pin(c.list_req.async_sample_stream());
        let mut c_describe = Box::pin(c.describe_req.async_sample_stream());
        // A request that does not decode is one of the other framing (or not a request
        // at all): it is passed over.
        loop {
            let sent = futures::select! {
                _ = stop => return,
                r = get.select_next_some() => match r {
                    Ok((id, q)) => { h.await_reader(e.get.response_writer_guid(), id.writer_gid.into()); e.get.send_response(id, rcl::GetParametersResponse {
                        values: h.get(&q.names),
                    }).map_err(|x| format!("{x:?}")) },
                    Err(_) => Ok(()),
                },
                r = types.select_next_some() => match r {
                    Ok((id, q)) => { h.await_reader(e.types.response_writer_guid(), id.writer_gid.into()); e.types.send_response(id, rcl::GetParameterTypesResponse {
                        values: h.types(&q.names),
                    }).map_err(|x| format!("{x:?}")) },
                    Err(_) => Ok(()),
                },
                r = set.select_next_some() => match r {
                    Ok((id, q)) => { h.await_reader(e.set.response_writer_guid(), id.writer_gid.into()); e.set.send_response(id, rcl::SetParametersResponse {
                        results: h.set(q.parameter),
                    }).map_err(|x| format!("{x:?}")) },
                    Err(_) => Ok(()),
                },
                r = atomic.select_next_some() => match r {
                    Ok((id, q)) => { h.await_reader(e.atomic.response_writer_guid(), id.writer_gid.into()); e.atomic.send_response(
                        id,
                        rcl::SetParametersAtomicallyResponse { result: h.set_atomically(q.parameter) },
                    ).map_err(|x| format!("{x:?}")) },
                    Err(_) => Ok(()),
                },
                r = list.select_next_some() => match r {
                    Ok((id, q)) => { h.await_reader(e.list.response_writer_guid(), id.writer_gid.into()); e.list.send_response(id, rcl::ListParametersResponse {
                        result: h.list(&q.prefixes, q.depth),
                    }).map_err(|x| format!("{x:?}")) },
                    Err(_) => Ok(()),
                },
                r = describe.select_next_some() => match r {
                    Ok((id, q)) => { h.await_reader(e.describe.response_writer_guid(), id.writer_gid.into()); e.describe.send_response(id, rcl::DescribeParametersResponse {
                        values: h.describe(&q.names),
                    }).map_err(|x| format!("{x:?}")) },
                    Err(_) => Ok(()),
                },
                r = c_get.select_next_some() => match r {
                    Ok(s) => { h.await_reader(c.get_rep.guid(), s.sample_info().writer_guid()); let q = s.into_value(); c.get_rep.write(GetResponse {
                        header: q.header, values: h.get(&q.names) }, None)
                        .map_err(|x| format!("{x:?}")) }
                    Err(_) => Ok(()),
                },
                r = c_types.select_next_some() => match r {
                    Ok(s) => { h.await_reader(c.types_rep.guid(), s.sample_info().writer_guid()); let q = s.into_value(); c.types_rep.write(TypesResponse {
                        header: q.header, types: h.types(&q.names) }, None)
                        .map_err(|x| format!("{x:?}")) }
                    Err(_) => Ok(()),
                },
                r = c_set.select_next_some() => match r {
                    Ok(s) => { h.await_reader(c.set_rep.guid(), s.sample_info().writer_guid()); let q = s.into_value(); c.set_rep.write(SetResponse {
                        header: q.header, results: h.set(q.parameters) }, None)
                        .map_err(|x| format!("{x:?}")) }
                    Err(_) => Ok(()),
                },
                r = c_list.select_next_some() => match r {
                    Ok(s) => { h.await_reader(c.list_rep.guid(), s.sample_info().writer_guid()); let q = s.into_value(); c.list_rep.write(ListResponse {
                        header: q.header, result: h.list(&q.prefixes, q.depth) }, None)
                        .map_err(|x| format!("{x:?}")) }
                    Err(_) => Ok(()),
                },
                r = c_describe.select_next_some() => match r {
                    Ok(s) => { h.await_reader(c.describe_rep.guid(), s.sample_info().writer_guid()); let q = s.into_value(); c.describe_rep.write(DescribeResponse {
                        header: q.header, descriptors: h.describe(&q.names) }, None)
                        .map_err(|x| format!("{x:?}")) }
                    Err(_) => Ok(()),
                },
            };
            if let Err(x) = sent {
                super::log(
                    node,
                    node.fully_qualified_name().trim_start_matches('/'),
                    ros2_client::ros2::LogLevel::Warn,
                    false,
                    &format!("a parameter service reply was not sent: {x}"),
                );
            }
        }
    }
}

/// The answers, from the node's parameter store.
struct Handler<'a> {
    node: &'a Node,
    hooks: &'a ParamHooks,
}

/// Longest a reply waits for the client's response reader to be matched. A reply
/// written before that is lost (the reply writer is volatile), and a client learns of
/// the server's endpoints before the server learns of all of the client's: the
/// request can come first. rmw_fastrtps waits 100 ms; a loaded machine needs longer.
const REPLY_MATCH_WAIT: std::time::Duration = std::time::Duration::from_secs(2);

impl Handler<'_> {
    /// Waits (up to [`REPLY_MATCH_WAIT`]) until the reply writer `writer` has matched a
    /// reader of the participant of `client`, the request's writer. Blocking: requests
    /// are answered one at a time on this thread anyway.
    fn await_reader(&self, writer: rustdds::GUID, client: rustdds::GUID) {
        let t0 = std::time::Instant::now();
        while !self.node.has_matched_reader_of(writer, client) && t0.elapsed() < REPLY_MATCH_WAIT {
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
    }

    fn get(&self, names: &[String]) -> Vec<raw::ParameterValue> {
        names
            .iter()
            .map(|n| {
                self.node
                    .get_parameter(n)
                    .unwrap_or(ParameterValue::NotSet)
                    .into()
            })
            .collect()
    }

    fn types(&self, names: &[String]) -> Vec<u8> {
        names
            .iter()
            .map(|n| self.node.get_parameter(n).as_ref().map_or(0, type_of))
            .collect()
    }

    fn set(&self, params: Vec<raw::Parameter>) -> Vec<raw::SetParametersResult> {
        params
            .into_iter()
            .map(|p| {
                let p = Parameter::from(p);
                self.node.set_parameter(&p.name, p.value).into()
            })
            .collect()
    }

    /// All or none: every value is checked before any is set.
    fn set_atomically(&self, params: Vec<raw::Parameter>) -> raw::SetParametersResult {
        let params: Vec<Parameter> = params.into_iter().map(Parameter::from).collect();
        let checked = params.iter().try_for_each(|p| {
            if !self.node.has_parameter(&p.name) {
                return Err(format!("{}: no such parameter", p.name));
            }
            (self.hooks.check)(&p.name, &p.value).map_err(|e| format!("{}: {e}", p.name))
        });
        let result = checked.and_then(|()| {
            params
                .into_iter()
                .try_for_each(|p| self.node.set_parameter(&p.name, p.value))
        });
        result.into()
    }

    /// rclcpp's rule: names under one of `prefixes` (all when none is given), at most
    /// `depth` levels below it (any depth for 0), and the prefixes of those names.
    fn list(&self, prefixes: &[String], depth: u64) -> rcl::ListParametersResult {
        let deep_enough = |rest: &str| depth == 0 || (rest.matches('.').count() as u64) < depth;
        let names: Vec<String> = self
            .node
            .list_parameters()
            .into_iter()
            .filter(|n| {
                if prefixes.is_empty() {
                    return deep_enough(n);
                }
                prefixes.iter().any(|p| {
                    n == p
                        || n.strip_prefix(p.as_str())
                            .and_then(|r| r.strip_prefix('.'))
                            .is_some_and(deep_enough)
                })
            })
            .collect();
        let mut found: Vec<String> = names
            .iter()
            .filter_map(|n| n.rsplit_once('.').map(|(p, _)| p.to_string()))
            .collect();
        found.sort();
        found.dedup();
        rcl::ListParametersResult {
            names,
            prefixes: found,
        }
    }

    fn describe(&self, names: &[String]) -> Vec<raw::ParameterDescriptor> {
        names
            .iter()
            .map(|n| descriptor(n, self.node.get_parameter(n).as_ref(), (self.hooks.spec)(n)))
            .collect()
    }
}

impl Cyclone {
    /// Readers and writers on `node_name`'s parameter service topics.
    fn new(ctx: &Context, node_name: &str) -> Result<Cyclone> {
        let dp = ctx.domain_participant();
        let qos = QosPolicyBuilder::new()
            .reliability(Reliability::Reliable {
                max_blocking_time: rustdds::Duration::from_millis(100),
            })
            .durability(Durability::Volatile)
            .history(History::KeepLast { depth: 10 })
            .build();
        let sub = dp.create_subscriber(&qos)?;
        let publ = dp.create_publisher(&qos)?;
        let topic = |service: &str, suffix: &str, ty: &str| {
            let prefix = if suffix == "Request" { "rq" } else { "rr" };
            let kind = if suffix == "Request" {
                "Request"
            } else {
                "Response"
            };
            // The message's type hash in USER_DATA, as the Enhanced servers announce it.
            let hash = parameter_services::type_hashes(ty).map(|(request, response)| {
                if suffix == "Request" {
                    request
                } else {
                    response
                }
            });
            let qos = match hash {
                Some(hash) => ros2_client::context::with_type_hash(qos.clone(), hash),
                None => qos.clone(),
            };
            dp.create_topic(
                format!("{prefix}/{node_name}/{service}{suffix}"),
                format!("rcl_interfaces::srv::dds_::{ty}_{kind}_"),
                &qos,
                TopicKind::NoKey,
            )
            .with_context(|| format!("creating the {service} topics"))
        };
        macro_rules! pair {
            ($service:literal, $ty:literal) => {
                (
                    sub.create_datareader_no_key(&topic($service, "Request", $ty)?, None)?,
                    publ.create_datawriter_no_key(&topic($service, "Reply", $ty)?, None)?,
                )
            };
        }
        let (set_req, set_rep) = pair!("set_parameters", "SetParameters");
        let (get_req, get_rep) = pair!("get_parameters", "GetParameters");
        let (list_req, list_rep) = pair!("list_parameters", "ListParameters");
        let (describe_req, describe_rep) = pair!("describe_parameters", "DescribeParameters");
        let (types_req, types_rep) = pair!("get_parameter_types", "GetParameterTypes");
        Ok(Cyclone {
            set_req,
            set_rep,
            get_req,
            get_rep,
            list_req,
            list_rep,
            describe_req,
            describe_rep,
            types_req,
            types_rep,
        })
    }
}
