//! Topics of types heapflow does not know at compile time, for the recorder's extra
//! topics (`heapflow record --topic /name`): their messages travel as raw CDR bytes, and
//! their `ros2msg` schema is assembled at run time from `.msg` files, the way rosbag2
//! finds them on a ROS 2 machine (`$AMENT_PREFIX_PATH/share/<pkg>/msg/<Type>.msg`) or in
//! directories the user names. A type whose definition cannot be found is an error, not
//! a bag with an empty schema: third-party readers could not decode it.

use crate::io::msgs::{MsgDef, defs};
use anyhow::{Context as _, Result, bail};
use rustdds::RepresentationIdentifier;
use rustdds::no_key::{Decode, DefaultDecoder, DeserializerAdapter};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One sample as it came off the wire.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawCdr {
    /// The serialized payload, its 4-byte encapsulation header included (what a bag's
    /// `cdr` message holds).
    pub bytes: Vec<u8>,
}

/// Never produced: taking raw bytes cannot fail.
#[derive(Debug, thiserror::Error)]
#[error("unreachable")]
pub struct NoError;

/// A reader adapter that keeps the payload as bytes instead of decoding it.
pub struct RawAdapter;

/// The decoder of [`RawAdapter`].
#[derive(Clone, Copy)]
pub struct RawDecoder;

impl<'de> Decode<'de, RawCdr> for RawDecoder {
    type Error = NoError;
    fn decode_bytes(
        self,
        input: &'de [u8],
        enc: RepresentationIdentifier,
    ) -> Result<RawCdr, NoError> {
        // RustDDS hands over the body without the encapsulation header; a bag stores it
        // with, options zero as ROS 2 writes them.
        let id: [u8; 2] = if enc == RepresentationIdentifier::CDR_LE {
            [0, 1]
        } else {
            [0, 0]
        };
        let mut bytes = Vec::with_capacity(input.len() + 4);
        bytes.extend_from_slice(&id);
        bytes.extend_from_slice(&[0, 0]);
        bytes.extend_from_slice(input);
        Ok(RawCdr { bytes })
    }
}

impl DeserializerAdapter<RawCdr> for RawAdapter {
    type Error = NoError;
    type Decoded = RawCdr;
    fn supported_encodings() -> &'static [RepresentationIdentifier] {
        &[
            RepresentationIdentifier::CDR_LE,
            RepresentationIdentifier::CDR_BE,
        ]
    }
    fn transform_decoded(decoded: RawCdr) -> RawCdr {
        decoded
    }
}

impl DefaultDecoder<RawCdr> for RawAdapter {
    type Decoder = RawDecoder;
    const DECODER: RawDecoder = RawDecoder;
}

/// `pkg::msg::dds_::Type_` (the DDS type name) as `pkg/msg/Type`, or None if it is not a
/// ROS 2 message type name.
pub fn ros_type_from_dds(dds: &str) -> Option<String> {
    let parts: Vec<&str> = dds.split("::").collect();
    match parts.as_slice() {
        [pkg, kind, "dds_", ty] if ty.ends_with('_') && ty.len() > 1 => {
            Some(format!("{pkg}/{kind}/{}", &ty[..ty.len() - 1]))
        }
        _ => None,
    }
}

/// `pkg/msg/Type` as `pkg::msg::dds_::Type_`.
pub fn dds_type_from_ros(ros: &str) -> Result<String> {
    match ros.split('/').collect::<Vec<_>>().as_slice() {
        [pkg, kind, ty] if !pkg.is_empty() && !ty.is_empty() => {
            Ok(format!("{pkg}::{kind}::dds_::{ty}_"))
        }
        _ => bail!("{ros:?} is not a ROS 2 type name of the form pkg/msg/Type"),
    }
}

const PRIMITIVES: &[&str] = &[
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring",
];

/// Finds message definitions: heapflow's own and the standard ones it carries, then
/// `.msg` files in the search directories.
#[derive(Debug, Clone, Default)]
pub struct MsgResolver {
    /// Directories searched, in order, for `<pkg>/msg/<Type>.msg` (a package's source
    /// folder's parent, or an install's `share/`).
    pub search: Vec<PathBuf>,
}

impl MsgResolver {
    /// The directories given, then `share/` of every prefix in `$AMENT_PREFIX_PATH`.
    pub fn new(dirs: &[PathBuf]) -> MsgResolver {
        let mut search = dirs.to_vec();
        if let Some(p) = std::env::var_os("AMENT_PREFIX_PATH") {
            search.extend(std::env::split_paths(&p).map(|d| d.join("share")));
        }
        MsgResolver { search }
    }

    fn builtin(type_name: &str) -> Option<&'static MsgDef> {
        defs::ALL.iter().copied().find(|d| d.type_name == type_name)
    }

    /// The text of one type's own `.msg` (no nested types), and where it came from.
    fn own_text(&self, type_name: &str) -> Result<String> {
        if let Some(d) = Self::builtin(type_name) {
            return Ok(d.text.to_string());
        }
        let (pkg, ty) = split_type(type_name)?;
        for dir in &self.search {
            let f = dir.join(pkg).join("msg").join(format!("{ty}.msg"));
            if f.is_file() {
                return std::fs::read_to_string(&f)
                    .with_context(|| format!("reading {}", f.display()));
            }
        }
        bail!(
            "no definition of {type_name}: looked for {pkg}/msg/{ty}.msg in {} (name the \
             directory holding the package with --msg-path, or source the ROS 2 setup that \
             sets AMENT_PREFIX_PATH)",
            if self.search.is_empty() {
                "no directories".to_string()
            } else {
                self.search
                    .iter()
                    .map(|d| d.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            }
        )
    }

    /// The full `ros2msg` schema of `type_name` (`pkg/msg/Type`): its own text, then each
    /// nested type once, after rosbag2's delimiter and `MSG: pkg/Type`.
    pub fn full_definition(&self, type_name: &str) -> Result<String> {
        let mut texts: BTreeMap<String, String> = BTreeMap::new();
        let mut order: Vec<String> = Vec::new();
        let mut stack = vec![type_name.to_string()];
        while let Some(t) = stack.pop() {
            if texts.contains_key(&t) {
                continue;
            }
            let text = self
                .own_text(&t)
                .with_context(|| format!("resolving the definition of {type_name}"))?;
            let (pkg, _) = split_type(&t)?;
            let mut deps = nested_types(&text, pkg)
                .with_context(|| format!("parsing the definition of {t}"))?;
            // Depth first in order of appearance: pushed reversed onto the stack.
            deps.reverse();
            stack.extend(deps.into_iter().filter(|d| !texts.contains_key(d)));
            order.push(t.clone());
            texts.insert(t, text);
        }
        let mut out = String::new();
        for (i, t) in order.iter().enumerate() {
            let text = &texts[t];
            if i > 0 {
                out.push('\n');
                out.push_str(&"=".repeat(80));
                out.push('\n');
                out.push_str("MSG: ");
                out.push_str(&t.replace("/msg/", "/"));
                out.push('\n');
            }
            out.push_str(text);
            if !text.ends_with('\n') {
                out.push('\n');
            }
        }
        Ok(out)
    }
}

fn split_type(type_name: &str) -> Result<(&str, &str)> {
    match type_name.split('/').collect::<Vec<_>>().as_slice() {
        [pkg, "msg", ty] if !pkg.is_empty() && !ty.is_empty() => Ok((pkg, ty)),
        _ => bail!("{type_name:?} is not a message type name of the form pkg/msg/Type"),
    }
}

/// The non-primitive field types of a `.msg` text, as `pkg/msg/Type`, in order of first
/// appearance; bare names are in `own_pkg`.
fn nested_types(text: &str, own_pkg: &str) -> Result<Vec<String>> {
    let mut out: Vec<String> = Vec::new();
    for (n, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let Some(ty) = line.split_whitespace().next() else {
            continue;
        };
        if line.split_whitespace().nth(1).is_none() {
            bail!("line {}: {raw:?} has a type but no field name", n + 1);
        }
        // Strip array and string bounds: `int32[3]`, `string<=10`, `Foo[<=5]`.
        let base = ty.split(['[', '<']).next().unwrap_or(ty);
        if PRIMITIVES.contains(&base) {
            continue;
        }
        let full = match base.split('/').collect::<Vec<_>>().as_slice() {
            [name] if *name == "Header" => "std_msgs/msg/Header".to_string(),
            [name] => format!("{own_pkg}/msg/{name}"),
            [pkg, name] => format!("{pkg}/msg/{name}"),
            [pkg, "msg", name] => format!("{pkg}/msg/{name}"),
            _ => bail!("line {}: field type {ty:?} is not a message type", n + 1),
        };
        if !out.contains(&full) {
            out.push(full);
        }
    }
    Ok(out)
}

/// A topic named on the command line: `/name` (type discovered from its publishers) or
/// `/name:pkg/msg/Type`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicRequest {
    /// Fully qualified ROS name, e.g. `/chatter`.
    pub topic: String,
    /// `pkg/msg/Type` if given.
    pub type_name: Option<String>,
}

impl std::str::FromStr for TopicRequest {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<TopicRequest> {
        let (topic, ty) = match s.split_once(':') {
            Some((t, ty)) => (t, Some(ty.to_string())),
            None => (s, None),
        };
        if !topic.starts_with('/') || topic.len() < 2 || topic.contains(char::is_whitespace) {
            bail!("topic {topic:?} must be a fully qualified ROS 2 name such as /chatter");
        }
        if let Some(t) = &ty {
            split_type(t).with_context(|| format!("the type of topic {topic}"))?;
        }
        Ok(TopicRequest {
            topic: topic.to_string(),
            type_name: ty,
        })
    }
}

/// Whether `dir` looks like a directory of packages (for a clear error on a typo).
pub fn check_msg_dir(dir: &Path) -> Result<()> {
    if !dir.is_dir() {
        bail!("--msg-path {}: not a directory", dir.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dds_and_ros_type_names_convert_both_ways() {
        assert_eq!(
            ros_type_from_dds("std_msgs::msg::dds_::String_").as_deref(),
            Some("std_msgs/msg/String")
        );
        assert_eq!(ros_type_from_dds("Foo"), None);
        assert_eq!(
            dds_type_from_ros("lab_msgs/msg/Temperature").unwrap(),
            "lab_msgs::msg::dds_::Temperature_"
        );
        assert!(dds_type_from_ros("lab_msgs").is_err());
    }

    #[test]
    fn a_definition_is_assembled_from_msg_files_with_nested_types_once() {
        let dir = std::env::temp_dir().join(format!("heapflow-msgres-{}", std::process::id()));
        let m = dir.join("lab_msgs/msg");
        std::fs::create_dir_all(&m).unwrap();
        std::fs::write(
            m.join("Reading.msg"),
            "std_msgs/Header header # stamp\nPoint[] points\nPoint origin\nfloat64 T_K\nuint8 OK=1\n",
        )
        .unwrap();
        std::fs::write(m.join("Point.msg"), "float64 x\nfloat64 y\n").unwrap();
        let r = MsgResolver {
            search: vec![dir.clone()],
        };
        let text = r.full_definition("lab_msgs/msg/Reading").unwrap();
        let sections: Vec<&str> = text.split(&"=".repeat(80)).collect();
        assert_eq!(sections.len(), 4, "{text}");
        assert!(sections[1].contains("MSG: std_msgs/Header"), "{text}");
        assert!(
            sections[2].contains("MSG: builtin_interfaces/Time"),
            "{text}"
        );
        assert!(
            sections[3].contains("MSG: lab_msgs/Point\nfloat64 x"),
            "{text}"
        );
        let err = r.full_definition("lab_msgs/msg/Missing").unwrap_err();
        assert!(
            format!("{err:#}").contains("lab_msgs/msg/Missing.msg"),
            "{err:#}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn topic_requests_parse_with_and_without_a_type() {
        let t: TopicRequest = "/chatter".parse().unwrap();
        assert_eq!(t.type_name, None);
        let t: TopicRequest = "/t:lab_msgs/msg/Reading".parse().unwrap();
        assert_eq!(t.type_name.as_deref(), Some("lab_msgs/msg/Reading"));
        assert!("chatter".parse::<TopicRequest>().is_err());
        assert!("/t:Reading".parse::<TopicRequest>().is_err());
    }
}
