//! RIHS01 type hashes (REP 2011), as ROS 2 Jazzy computes them: the SHA-256 of a type's
//! description (its fields, and those of every type it nests, by name and type) in one
//! fixed JSON form. Jazzy's RMWs announce the hash of each endpoint's type (rmw_fastrtps
//! in the endpoint's USER_DATA, `typehash=RIHS01_<hex>;`), tools compare them to detect
//! mismatched definitions, and rosbag2 writes them into a bag's `type_description_hash`.
//!
//! The description is built from the full `ros2msg` schema text heapflow already has for
//! every type it publishes or records ([`crate::io::msgs::MsgDef::full_text`], or one
//! assembled from `.msg` files for foreign topics): the type's own `.msg` text, then each
//! nested type after a line of `=` and `MSG: pkg/Type`. Comments, constants and default
//! values do not enter the hash.

use sha2::{Digest, Sha256};
use std::collections::{BTreeMap, BTreeSet};

/// Why a schema text has no type hash.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TypeHashError {
    /// A type name not of the form `pkg/msg/Type` (or `pkg/Type` in a `MSG:` line).
    #[error("{0:?} is not a message type name (pkg/msg/Type)")]
    BadTypeName(String),
    /// A field line that does not read as `TYPE NAME [DEFAULT]`.
    #[error("{type_name}: cannot read the field line {line:?}")]
    BadField { type_name: String, line: String },
    /// A nested type whose definition is not in the schema text.
    #[error("{type_name} uses {nested}, whose definition is not in the schema text")]
    Missing { type_name: String, nested: String },
}

/// `type_description_interfaces/FieldType` ids of the primitive `.msg` types (as their
/// IDL form maps them: `char` is a `uint8`, `byte` an `octet`).
fn primitive_id(t: &str) -> Option<u8> {
    Some(match t {
        "int8" => 2,
        "uint8" | "char" => 3,
        "int16" => 4,
        "uint16" => 5,
        "int32" => 6,
        "uint32" => 7,
        "int64" => 8,
        "uint64" => 9,
        "float32" => 10,
        "float64" => 11,
        "bool" => 15,
        "byte" => 16,
        "string" => 17,
        "wstring" => 18,
        _ => return None,
    })
}
const NESTED: u8 = 1;
const BOUNDED_STRING: u8 = 21;
const BOUNDED_WSTRING: u8 = 22;
/// Added to an element's id: fixed array, bounded sequence, unbounded sequence.
const ARRAY: u8 = 48;
const BOUNDED_SEQUENCE: u8 = 96;
const UNBOUNDED_SEQUENCE: u8 = 144;

/// One field of an individual type description.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Field {
    name: String,
    type_id: u8,
    capacity: u64,
    string_capacity: u64,
    nested_type_name: String,
}

/// `pkg/msg/Type` from `pkg/Type` or `pkg/msg/Type`.
fn full_name(name: &str) -> Result<String, TypeHashError> {
    let parts: Vec<&str> = name.split('/').collect();
    let ok = |s: &str| !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
    match parts.as_slice() {
        [pkg, ty] if ok(pkg) && ok(ty) => Ok(format!("{pkg}/msg/{ty}")),
        [pkg, "msg", ty] if ok(pkg) && ok(ty) => Ok(name.to_string()),
        _ => Err(TypeHashError::BadTypeName(name.to_string())),
    }
}

fn number(s: &str) -> Option<u64> {
    s.parse().ok()
}

/// The fields of one `.msg` text of type `type_name` (`pkg/msg/Type`).
fn parse_fields(type_name: &str, text: &str) -> Result<Vec<Field>, TypeHashError> {
    let pkg = type_name.split('/').next().unwrap_or_default();
    let bad = |line: &str| TypeHashError::BadField {
        type_name: type_name.to_string(),
        line: line.to_string(),
    };
    let mut fields = Vec::new();
    for raw in text.lines() {
        let line = raw.split('#').next().unwrap_or_default().trim();
        if line.is_empty() {
            continue;
        }
        let mut tokens = line.split_whitespace();
        let (Some(ty), Some(name)) = (tokens.next(), tokens.next()) else {
            return Err(bad(raw));
        };
        // A constant (`TYPE NAME=VALUE` or `TYPE NAME = VALUE`) is not a field.
        if name.contains('=') || tokens.next().is_some_and(|t| t.starts_with('=')) {
            continue;
        }
        let (elem, suffix) = match ty.find('[') {
            Some(i) if ty.ends_with(']') => (&ty[..i], Some(&ty[i + 1..ty.len() - 1])),
            Some(_) => return Err(bad(raw)),
            None => (ty, None),
        };
        let (mut type_id, string_capacity, nested_type_name) =
            if let Some((base, bound)) = elem.split_once("<=") {
                let n = number(bound).ok_or_else(|| bad(raw))?;
                let id = match base {
                    "string" => BOUNDED_STRING,
                    "wstring" => BOUNDED_WSTRING,
                    _ => return Err(bad(raw)),
                };
                (id, n, String::new())
            } else if let Some(id) = primitive_id(elem) {
                (id, 0, String::new())
            } else {
                let nested = match elem {
                    "Header" => "std_msgs/msg/Header".to_string(),
                    e if e.contains('/') => full_name(e)?,
                    e => full_name(&format!("{pkg}/{e}"))?,
                };
                (NESTED, 0, nested)
            };
        let mut capacity = 0;
        match suffix {
            None => {}
            Some("") => type_id += UNBOUNDED_SEQUENCE,
            Some(s) => match s.strip_prefix("<=") {
                Some(n) => {
                    capacity = number(n).ok_or_else(|| bad(raw))?;
                    type_id += BOUNDED_SEQUENCE;
                }
                None => {
                    capacity = number(s).ok_or_else(|| bad(raw))?;
                    type_id += ARRAY;
                }
            },
        }
        fields.push(Field {
            name: name.to_string(),
            type_id,
            capacity,
            string_capacity,
            nested_type_name,
        });
    }
    if fields.is_empty() {
        // rosidl gives an empty message one placeholder member.
        fields.push(Field {
            name: "structure_needs_at_least_one_member".into(),
            type_id: 3,
            capacity: 0,
            string_capacity: 0,
            nested_type_name: String::new(),
        });
    }
    Ok(fields)
}

/// The `.msg` texts in a full schema text, by `pkg/msg/Type`: the first is `type_name`'s.
fn sections(type_name: &str, schema: &str) -> Result<BTreeMap<String, String>, TypeHashError> {
    let mut out = BTreeMap::new();
    let mut name = full_name(type_name)?;
    let mut text = String::new();
    let mut lines = schema.lines().peekable();
    while let Some(line) = lines.next() {
        let is_bar = line.len() >= 3 && line.chars().all(|c| c == '=');
        if is_bar && lines.peek().is_some_and(|l| l.starts_with("MSG: ")) {
            let next = lines.next().unwrap_or_default();
            out.insert(std::mem::take(&mut name), std::mem::take(&mut text));
            name = full_name(next["MSG: ".len()..].trim())?;
            continue;
        }
        text.push_str(line);
        text.push('\n');
    }
    out.insert(name, text);
    Ok(out)
}

/// A JSON string (the names here are ASCII identifiers; escaping kept for safety).
fn json_str(s: &str) -> String {
    serde_json::to_string(s).expect("a string serialises")
}

/// One individual type description in the hashed JSON form (no default values).
fn individual_json(type_name: &str, fields: &[Field]) -> String {
    let fields: Vec<String> = fields
        .iter()
        .map(|f| {
            format!(
                "{{\"name\": {}, \"type\": {{\"type_id\": {}, \"capacity\": {}, \
                 \"string_capacity\": {}, \"nested_type_name\": {}}}}}",
                json_str(&f.name),
                f.type_id,
                f.capacity,
                f.string_capacity,
                json_str(&f.nested_type_name)
            )
        })
        .collect();
    format!(
        "{{\"type_name\": {}, \"fields\": [{}]}}",
        json_str(type_name),
        fields.join(", ")
    )
}

/// The JSON text whose SHA-256 is the type hash: the type's description and, sorted by
/// name, those of every type it nests (directly or not).
fn hashed_json(type_name: &str, schema: &str) -> Result<String, TypeHashError> {
    let main = full_name(type_name)?;
    let texts = sections(&main, schema)?;
    let mut parsed: BTreeMap<String, Vec<Field>> = BTreeMap::new();
    let mut todo = vec![main.clone()];
    let mut seen = BTreeSet::from([main.clone()]);
    while let Some(t) = todo.pop() {
        let text = texts.get(&t).ok_or_else(|| TypeHashError::Missing {
            type_name: main.clone(),
            nested: t.clone(),
        })?;
        let fields = parse_fields(&t, text)?;
        for f in &fields {
            if !f.nested_type_name.is_empty() && seen.insert(f.nested_type_name.clone()) {
                todo.push(f.nested_type_name.clone());
            }
        }
        parsed.insert(t, fields);
    }
    let referenced: Vec<String> = parsed
        .iter()
        .filter(|(name, _)| **name != main)
        .map(|(name, fields)| individual_json(name, fields))
        .collect();
    Ok(format!(
        "{{\"type_description\": {}, \"referenced_type_descriptions\": [{}]}}",
        individual_json(&main, &parsed[&main]),
        referenced.join(", ")
    ))
}

/// The RIHS01 hash of `type_name` (`pkg/msg/Type`) whose full `ros2msg` schema text is
/// `schema`: `RIHS01_` and 64 lowercase hex digits.
pub fn rihs01(type_name: &str, schema: &str) -> Result<String, TypeHashError> {
    let json = hashed_json(type_name, schema)?;
    let digest = Sha256::digest(json.as_bytes());
    let hex: String = digest.iter().map(|b| format!("{b:02x}")).collect();
    Ok(format!("RIHS01_{hex}"))
}

/// The RIHS01 hash of one of heapflow's message types.
///
/// # Panics
/// Never for the types of [`crate::io::msgs`] (each is checked by a test).
pub fn of<T: crate::io::msgs::RosMessage>() -> String {
    rihs01(T::TYPE_NAME, &T::definition())
        .unwrap_or_else(|e| panic!("{}: no type hash: {e}", T::TYPE_NAME))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::msgs::defs;

    /// The hashes in the type descriptions ROS 2 Jazzy installs
    /// (`share/<pkg>/msg/<Type>.json`, rosidl 4.6.6), for the standard types heapflow
    /// embeds; heapflow_msgs' own are checked against a colcon build in
    /// tests/ros/real_ros2.rs.
    #[test]
    fn standard_types_hash_as_jazzy_installs_them() {
        for (def, want) in [
            (
                &defs::CLOCK,
                "RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564",
            ),
            (
                &defs::TIME,
                "RIHS01_b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197",
            ),
            (
                &defs::POINT_CLOUD2,
                "RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5",
            ),
        ] {
            assert_eq!(
                rihs01(def.type_name, &def.full_text()).unwrap(),
                want,
                "{}",
                def.type_name
            );
        }
    }

    /// ros2-client announces Clock's hash on the /clock reader of a node with
    /// `use_sim_time` (vendor/ros2-client's patch): the same.
    #[test]
    fn ros2_client_s_clock_hash_is_ours() {
        assert_eq!(
            of::<crate::io::msgs::Clock>(),
            ros2_client::builtin_topics::clock::TYPE_HASH
        );
    }

    #[test]
    fn every_heapflow_type_has_a_hash() {
        for def in defs::ALL {
            let h = rihs01(def.type_name, &def.full_text()).unwrap();
            assert!(h.starts_with("RIHS01_") && h.len() == 7 + 64, "{h}");
        }
    }

    #[test]
    fn fields_read_as_rosidl_reads_them() {
        let f = parse_fields(
            "p/msg/T",
            "# c\nuint8 A = 1\nint32 B=2\nchar c\nbyte b\nstring<=5 s 'x'\nfloat32[] v\n\
             float64[3] a\nint8[<=4] q\nstring<=3[2] n  # trailing\nOther o\np2/X x\n",
        )
        .unwrap();
        let ids: Vec<(u8, u64, u64, &str)> = f
            .iter()
            .map(|f| {
                (
                    f.type_id,
                    f.capacity,
                    f.string_capacity,
                    f.nested_type_name.as_str(),
                )
            })
            .collect();
        assert_eq!(
            ids,
            [
                (3, 0, 0, ""),
                (16, 0, 0, ""),
                (21, 0, 5, ""),
                (154, 0, 0, ""),
                (59, 3, 0, ""),
                (98, 4, 0, ""),
                (69, 2, 3, ""),
                (1, 0, 0, "p/msg/Other"),
                (1, 0, 0, "p2/msg/X"),
            ]
        );
        assert_eq!(
            parse_fields("p/msg/E", "# nothing\n").unwrap()[0].name,
            "structure_needs_at_least_one_member"
        );
    }

    #[test]
    fn a_missing_nested_definition_is_an_error() {
        let e = rihs01("p/msg/T", "q/Other o\n").unwrap_err();
        assert!(e.to_string().contains("q/msg/Other"), "{e}");
        let e = rihs01("not a type", "int8 x\n").unwrap_err();
        assert!(e.to_string().contains("pkg/msg/Type"), "{e}");
    }
}
