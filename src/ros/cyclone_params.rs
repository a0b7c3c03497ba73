//! Parameter services (get, set, list, describe, get types) for clients on
//! rmw_cyclonedds. ros2-client's parameter services
//! answer requests framed the way rmw_fastrtps frames them (the request id travels as
//! the RTPS related-sample-identity); rmw_cyclonedds instead puts a 16-byte request
//! header (cdds_request_header_t: the client's 64-bit writer guid and a 64-bit
//! sequence number) in front of the request body, on the same `rq/<node>/<service>
//! Request` topics, and expects it back in front of the reply body on `rr/...Reply`.
//! These readers decode only requests of that shape (a request of the other framing
//! does not decode as one: its body would have to be read as a header first) and answer
//! them through the node's own parameter store, so validation and
//! `/parameter_events` are the same for both.

use anyhow::{Context as _, Result};
use ros2_client::parameters::raw;
use ros2_client::{Context, Node, ParameterValue};
use rustdds::no_key::{DataReader, DataWriter};
use rustdds::policy::{Durability, History, Reliability};
use rustdds::{CDRDeserializerAdapter, CDRSerializerAdapter, QosPolicyBuilder, TopicKind};
use serde::{Deserialize, Serialize};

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

/// rcl_interfaces/msg/ListParametersResult.
#[derive(Debug, Serialize)]
struct ListResult {
    names: Vec<String>,
    prefixes: Vec<String>,
}

#[derive(Debug, Serialize)]
struct ListResponse {
    header: CddsHeader,
    result: ListResult,
}

type Reader<T> = DataReader<T, CDRDeserializerAdapter<T>>;
type Writer<T> = DataWriter<T, CDRSerializerAdapter<T>>;

/// The Cyclone-framed get/set parameter services of one node.
pub struct CycloneParams {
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

/// The ROS 2 parameter type (rcl_interfaces/msg/ParameterType) of a value.
fn type_of(v: &ParameterValue) -> u8 {
    v.to_parameter_type() as u8
}

/// The descriptor of parameter `name` (value `v`): from heapflow's scene table (unit,
/// default, range, whether it may change live) where the name is a scene key.
pub fn descriptor(name: &str, v: Option<&ParameterValue>) -> raw::ParameterDescriptor {
    use crate::scene::ParamDescriptor;
    use std::ops::Bound;
    let ty = v.map_or(0, type_of);
    let mut d = raw::ParameterDescriptor {
        name: name.to_string(),
        r#type: ty,
        description: String::new(),
        additional_constraints: String::new(),
        read_only: false,
        dynamic_typing: false,
        floating_point_range: Vec::new(),
        integer_range: Vec::new(),
    };
    let Some(p): Option<&ParamDescriptor> = crate::scene::descriptor(name) else {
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
        constraints.push("fixed while the simulation runs".to_string());
    }
    d.additional_constraints = constraints.join("; ");
    // ROS 2 ranges are closed at both ends; open or half-open ones stay in the text.
    if let (Bound::Included(lo), Bound::Included(hi)) = (p.range.min, p.range.max) {
        match p.kind {
            crate::scene::ParamKind::Integer => d.integer_range.push(raw::IntegerRange {
                from_value: lo as i64,
                to_value: hi as i64,
                step: 0,
            }),
            crate::scene::ParamKind::Double => {
                d.floating_point_range.push(raw::FloatingPointRange {
                    from_value: lo,
                    to_value: hi,
                    step: 0.0,
                })
            }
            _ => {}
        }
    }
    d
}

impl CycloneParams {
    /// Readers and writers on `node_name`'s parameter service topics.
    pub fn new(ctx: &Context, node_name: &str) -> Result<CycloneParams> {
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
            dp.create_topic(
                format!("{prefix}/{node_name}/{service}{suffix}"),
                format!(
                    "rcl_interfaces::srv::dds_::{ty}_{}_",
                    if suffix == "Request" {
                        "Request"
                    } else {
                        "Response"
                    }
                ),
                &qos,
                TopicKind::NoKey,
            )
            .with_context(|| format!("creating the {service} topics"))
        };
        Ok(CycloneParams {
            set_req: sub.create_datareader_no_key(
                &topic("set_parameters", "Request", "SetParameters")?,
                None,
            )?,
            set_rep: publ.create_datawriter_no_key(
                &topic("set_parameters", "Reply", "SetParameters")?,
                None,
            )?,
            get_req: sub.create_datareader_no_key(
                &topic("get_parameters", "Request", "GetParameters")?,
                None,
            )?,
            get_rep: publ.create_datawriter_no_key(
                &topic("get_parameters", "Reply", "GetParameters")?,
                None,
            )?,
            list_req: sub.create_datareader_no_key(
                &topic("list_parameters", "Request", "ListParameters")?,
                None,
            )?,
            list_rep: publ.create_datawriter_no_key(
                &topic("list_parameters", "Reply", "ListParameters")?,
                None,
            )?,
            describe_req: sub.create_datareader_no_key(
                &topic("describe_parameters", "Request", "DescribeParameters")?,
                None,
            )?,
            describe_rep: publ.create_datawriter_no_key(
                &topic("describe_parameters", "Reply", "DescribeParameters")?,
                None,
            )?,
            types_req: sub.create_datareader_no_key(
                &topic("get_parameter_types", "Request", "GetParameterTypes")?,
                None,
            )?,
            types_rep: publ.create_datawriter_no_key(
                &topic("get_parameter_types", "Reply", "GetParameterTypes")?,
                None,
            )?,
        })
    }

    /// Answers every pending request through `node`'s parameters; returns how many.
    pub fn poll(&mut self, node: &Node) -> Result<u64> {
        let mut n = 0;
        while let Some(req) = next(&mut self.set_req)? {
            let results = req
                .parameters
                .into_iter()
                .map(|p| {
                    let p = ros2_client::Parameter::from(p);
                    match node.set_parameter(&p.name, p.value) {
                        Ok(()) => raw::SetParametersResult {
                            successful: true,
                            reason: String::new(),
                        },
                        Err(reason) => raw::SetParametersResult {
                            successful: false,
                            reason,
                        },
                    }
                })
                .collect();
            self.set_rep
                .write(
                    SetResponse {
                        header: req.header,
                        results,
                    },
                    None,
                )
                .map_err(|e| anyhow::anyhow!("replying to set_parameters: {e:?}"))?;
            n += 1;
        }
        while let Some(req) = next(&mut self.get_req)? {
            let values = req
                .names
                .iter()
                .map(|name| {
                    raw::ParameterValue::from(
                        node.get_parameter(name).unwrap_or(ParameterValue::NotSet),
                    )
                })
                .collect();
            self.get_rep
                .write(
                    GetResponse {
                        header: req.header,
                        values,
                    },
                    None,
                )
                .map_err(|e| anyhow::anyhow!("replying to get_parameters: {e:?}"))?;
            n += 1;
        }
        while let Some(req) = next(&mut self.list_req)? {
            // Names under any of the prefixes (all when none is given). The depth is
            // not applied: heapflow's names are at most two levels deep.
            let _ = req.depth;
            let names: Vec<String> = node
                .list_parameters()
                .into_iter()
                .filter(|n| {
                    req.prefixes.is_empty()
                        || req.prefixes.iter().any(|p| n.starts_with(&format!("{p}.")))
                })
                .collect();
            self.list_rep
                .write(
                    ListResponse {
                        header: req.header,
                        result: ListResult {
                            names,
                            prefixes: Vec::new(),
                        },
                    },
                    None,
                )
                .map_err(|e| anyhow::anyhow!("replying to list_parameters: {e:?}"))?;
            n += 1;
        }
        while let Some(req) = next(&mut self.describe_req)? {
            let descriptors = req
                .names
                .iter()
                .map(|name| descriptor(name, node.get_parameter(name).as_ref()))
                .collect();
            self.describe_rep
                .write(
                    DescribeResponse {
                        header: req.header,
                        descriptors,
                    },
                    None,
                )
                .map_err(|e| anyhow::anyhow!("replying to describe_parameters: {e:?}"))?;
            n += 1;
        }
        while let Some(req) = next(&mut self.types_req)? {
            let types = req
                .names
                .iter()
                .map(|name| node.get_parameter(name).as_ref().map_or(0, type_of))
                .collect();
            self.types_rep
                .write(
                    TypesResponse {
                        header: req.header,
                        types,
                    },
                    None,
                )
                .map_err(|e| anyhow::anyhow!("replying to get_parameter_types: {e:?}"))?;
            n += 1;
        }
        Ok(n)
    }
}

/// The next request of the rmw_cyclonedds framing. Requests of the rmw_fastrtps framing
/// share the topic and do not decode as one; they are ros2-client's to answer and are
/// passed over here.
fn next<T: 'static + serde::de::DeserializeOwned>(r: &mut Reader<T>) -> Result<Option<T>> {
    // Bounded, in case a sample that fails to decode were not consumed.
    for _ in 0..1000 {
        match r.take_next_sample() {
            Ok(Some(s)) => return Ok(Some(s.into_value())),
            Ok(None) => return Ok(None),
            Err(rustdds::dds::ReadError::Deserialization { .. }) => continue,
            Err(e) => return Err(anyhow::anyhow!("reading parameter requests: {e}")),
        }
    }
    Ok(None)
}
