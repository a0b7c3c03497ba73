//! Reading and writing scene files in ROS 2 parameter-file form.
//!
//! Under `ros__parameters`, nested maps and dotted keys are the same thing (ROS 2
//! flattens both to dotted parameter names), so `contact: {k_n: 1e4}` and
//! `contact.k_n: 1e4` are both accepted; giving one key both ways is an error.

use std::collections::HashSet;
use std::sync::LazyLock;

use serde_yaml_ng::{Mapping, Value};

use super::grains::{GrainSpec, grain_fields};
use super::params::{ParamValue, check_value};
use super::{
    DEFAULT_NODE_NAME, Scene, SceneError, closest, descriptor, descriptors, unknown_key_message,
};

const ROS_PARAMS: &str = "ros__parameters";

/// Whether top-level key `key` of a parameter file is node `node`'s section: the name,
/// or the name with a leading `/`, as ROS 2 accepts.
fn names_node(key: &str, node: &str) -> bool {
    key.strip_prefix('/').unwrap_or(key) == node
}

/// The `ros__parameters` map of node `node`'s section in a ROS 2 parameter file read
/// as YAML (`heapflow_sim:` or `/heapflow_sim:`), `None` when the file has no such
/// section. The one reader of node sections: scene files and every section of a
/// launch file go through it. Errors name the file (`origin`) and the node; `key` is
/// `ros__parameters` or the stray key (`heapflow_sim.dimension`).
pub fn node_params<'a>(
    doc: &'a Value,
    node: &str,
    origin: &str,
) -> Result<Option<&'a Mapping>, SceneError> {
    let Value::Mapping(top) = doc else {
        return Ok(None);
    };
    let section = top
        .iter()
        .find(|(k, _)| k.as_str().is_some_and(|k| names_node(k, node)));
    match section {
        Some((k, v)) => section_params(k.as_str().unwrap_or(node), v, origin).map(Some),
        None => Ok(None),
    }
}

/// The `ros__parameters` map of the section `section` of node `node` (an empty map for
/// `ros__parameters:` with nothing under it).
fn section_params<'a>(
    node: &str,
    section: &'a Value,
    origin: &str,
) -> Result<&'a Mapping, SceneError> {
    static EMPTY: LazyLock<Mapping> = LazyLock::new(Mapping::new);
    let Value::Mapping(m) = section else {
        return Err(SceneError::at(
            origin,
            ROS_PARAMS,
            format!(
                "node section `{node}` must be a map with `{ROS_PARAMS}`, got {}",
                what(section)
            ),
        ));
    };
    if !m.contains_key(ROS_PARAMS) {
        let found: Vec<String> = m.keys().map(|k| format!("`{}`", short(k))).collect();
        let found = if found.is_empty() {
            String::new()
        } else {
            format!("; found {}", found.join(", "))
        };
        return Err(SceneError::at(
            origin,
            ROS_PARAMS,
            format!(
                "node section `{node}` has no `{ROS_PARAMS}` map (the node's parameters go \
                 under `{node}:` / `{ROS_PARAMS}:`){found}"
            ),
        ));
    }
    if let Some(key) = m.keys().find(|k| k.as_str() != Some(ROS_PARAMS)) {
        return Err(SceneError::at(
            origin,
            &format!("{node}.{}", short(key)),
            format!("unknown key in node section `{node}`, which holds only `{ROS_PARAMS}`"),
        ));
    }
    match m.get(ROS_PARAMS) {
        Some(Value::Mapping(p)) => Ok(p),
        // `ros__parameters:` with nothing under it: all defaults.
        Some(Value::Null) => Ok(&EMPTY),
        other => {
            let got = other.map_or_else(|| "nothing".to_string(), what);
            Err(SceneError::at(
                origin,
                ROS_PARAMS,
                format!("`{node}.{ROS_PARAMS}` must be a map of parameters, got {got}"),
            ))
        }
    }
}

/// Parses `text`; `want` picks a node section by name, `None` takes the only section
/// or else the `heapflow_sim` one.
pub(super) fn parse(text: &str, origin: &str, want: Option<&str>) -> Result<Scene, SceneError> {
    parse_value(read_document(text, origin)?, origin, want)
}

/// [bytes] the largest scene or launch file read (a `grains` list of 10^5 grains
/// takes about 10 MB).
pub const MAX_FILE_BYTES: usize = 64 << 20;
/// The deepest nesting of maps and lists read; heapflow's own files nest 3 deep.
pub const MAX_DEPTH: usize = 64;

/// The YAML document of a scene or launch file, refused before the parser sees it when
/// it is larger than [`MAX_FILE_BYTES`] or nests deeper than [`MAX_DEPTH`] (the parser
/// takes time superlinear in the depth: 10^5 nested `{a:` took 56 s).
pub fn read_document(text: &str, origin: &str) -> Result<Value, SceneError> {
    if text.len() > MAX_FILE_BYTES {
        return Err(SceneError::new(
            origin,
            None,
            format!(
                "the file is {} bytes; scene and launch files are limited to {MAX_FILE_BYTES}",
                text.len()
            ),
        ));
    }
    if let Some((depth, line)) = too_deep(text) {
        return Err(SceneError::new(
            origin,
            None,
            format!(
                "line {line}: nesting {depth} deep; scene and launch files are limited to \
                 {MAX_DEPTH} levels of maps and lists"
            ),
        ));
    }
    serde_yaml_ng::from_str(text).map_err(|e| syntax_error(origin, &e))
}

/// The first (depth, line) past [`MAX_DEPTH`]: flow brackets (`{`, `[`) outside quotes
/// and comments, plus the block indentation levels open at that line. One pass, so
/// that a hostile file costs what its length does.
fn too_deep(text: &str) -> Option<(usize, usize)> {
    let mut indents: Vec<usize> = Vec::new();
    let mut flow = 0usize;
    for (n, line) in text.lines().enumerate() {
        let body = line.trim_start_matches(' ');
        if flow == 0 && !body.is_empty() && !body.starts_with('#') {
            let indent = line.len() - body.len();
            while indents.last().is_some_and(|&i| i >= indent) {
                indents.pop();
            }
            indents.push(indent);
        }
        let mut quote = None;
        for c in body.chars() {
            match (quote, c) {
                (Some(q), c) if c == q => quote = None,
                (Some(_), _) => {}
                (None, '\'' | '"') => quote = Some(c),
                (None, '#') => break,
                (None, '{' | '[') => flow += 1,
                (None, '}' | ']') => flow = flow.saturating_sub(1),
                _ => {}
            }
            if indents.len() + flow > MAX_DEPTH {
                return Some((indents.len() + flow, n + 1));
            }
        }
        if indents.len() + flow > MAX_DEPTH {
            return Some((indents.len() + flow, n + 1));
        }
    }
    None
}

/// [`parse`] on a document already read (a launch file's, read once for all its nodes).
pub(super) fn parse_value(
    doc: Value,
    origin: &str,
    want: Option<&str>,
) -> Result<Scene, SceneError> {
    let top = match doc {
        Value::Mapping(m) if !m.is_empty() => m,
        Value::Null => {
            return Err(SceneError::new(
                origin,
                None,
                "the file is empty; a scene file is a ROS 2 parameter file, \
                 `heapflow_sim: {ros__parameters: {...}}`",
            ));
        }
        other => {
            return Err(SceneError::new(
                origin,
                None,
                format!(
                    "expected a map of node names at the top level \
                     (`heapflow_sim: {{ros__parameters: ...}}`), got {}",
                    what(&other)
                ),
            ));
        }
    };

    let mut sections: Vec<(String, &Value)> = Vec::new();
    for (k, v) in &top {
        let Some(name) = k.as_str() else {
            return Err(SceneError::new(
                origin,
                None,
                format!("top-level key {} is not a node name", short(k)),
            ));
        };
        sections.push((name.to_string(), v));
    }
    let chosen = match want {
        Some(node) => sections.iter().position(|(k, _)| names_node(k, node)),
        None if sections.len() == 1 => Some(0),
        None => sections
            .iter()
            .position(|(k, _)| names_node(k, DEFAULT_NODE_NAME)),
    };
    // The other sections are ignored only if they are other nodes' parameters; anything
    // else is most likely a scene key written outside the node section.
    for (i, (k, v)) in sections.iter().enumerate() {
        if chosen != Some(i) && !is_node_section(v) && (sections.len() > 1 || is_scene_key(k)) {
            return Err(SceneError::at(origin, k, not_a_node_section(k)));
        }
    }
    let Some(chosen) = chosen else {
        let names: Vec<String> = sections.iter().map(|(k, _)| format!("`{k}`")).collect();
        return Err(SceneError::new(
            origin,
            None,
            format!(
                "no section for node `{}`; the file has {}",
                want.unwrap_or(DEFAULT_NODE_NAME),
                names.join(", ")
            ),
        ));
    };

    let (node, section) = &sections[chosen];
    if sections.len() == 1 && !matches!(section, Value::Mapping(_)) && is_scene_key(node) {
        return Err(SceneError::at(origin, node, not_a_node_section(node)));
    }
    let params = section_params(node, section, origin)?;

    let mut walk = Walk {
        origin,
        scene: Scene::default(),
        seen: HashSet::new(),
    };
    walk.scene.node_name = node.clone();
    walk.map("", params)?;
    let mut scene = walk.scene;
    if scene.grains.is_some() && !walk.seen.contains("base.enabled") {
        // An explicit-grains scene is a validation scene: no base unless asked for.
        scene.base.enabled = false;
    }
    let seen = &walk.seen;
    scene.fidelity_note =
        super::fidelity::apply(&mut scene, origin, &|k| seen.contains(k))?.map(|c| c.note);
    scene.check(origin)?;
    Ok(scene)
}

fn syntax_error(origin: &str, e: &serde_yaml_ng::Error) -> SceneError {
    let at = e
        .location()
        .map(|l| format!(" at line {}, column {}", l.line(), l.column()))
        .unwrap_or_default();
    SceneError::new(origin, None, format!("YAML syntax error{at}: {e}"))
}

fn is_node_section(v: &Value) -> bool {
    matches!(v, Value::Mapping(m) if m.contains_key(ROS_PARAMS))
}

fn is_scene_key(name: &str) -> bool {
    name == "grains"
        || descriptors()
            .iter()
            .any(|d| d.name == name || d.section() == name)
}

fn not_a_node_section(key: &str) -> String {
    if is_scene_key(key) {
        format!(
            "is a scene key outside the node section; scene keys go under \
             `{DEFAULT_NODE_NAME}:` / `{ROS_PARAMS}:`"
        )
    } else {
        format!("top-level key is not a node section (a map with `{ROS_PARAMS}`)")
    }
}

/// A YAML key or value, short, for messages.
fn short(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        other => serde_yaml_ng::to_string(other)
            .map(|s| s.trim().to_string())
            .unwrap_or_else(|_| "?".to_string()),
    }
}

/// What a value that is not a scalar of the right type is, for messages.
fn what(v: &Value) -> String {
    match v {
        Value::Null => "nothing (null)".to_string(),
        Value::Sequence(_) => "a list".to_string(),
        Value::Mapping(_) => "a map".to_string(),
        Value::Tagged(t) => format!("a value tagged {}", t.tag),
        _ => match scalar(v) {
            Ok(p) => p.describe(),
            Err(w) => w,
        },
    }
}

/// A YAML scalar as a parameter value, or what it is instead.
fn scalar(v: &Value) -> Result<ParamValue, String> {
    match v {
        Value::Bool(b) => Ok(ParamValue::Bool(*b)),
        Value::String(s) => Ok(ParamValue::String(s.clone())),
        Value::Number(n) => {
            if let Some(i) = n.as_i64() {
                Ok(ParamValue::Integer(i))
            } else if n.is_u64() {
                Err(format!("integer {n}, too large for a 64-bit parameter"))
            } else {
                Ok(ParamValue::Double(n.as_f64().unwrap_or(f64::NAN)))
            }
        }
        other => Err(what(other)),
    }
}

struct Walk<'a> {
    origin: &'a str,
    scene: Scene,
    seen: HashSet<String>,
}

impl Walk<'_> {
    fn err(&self, key: &str, message: impl Into<String>) -> SceneError {
        SceneError::at(self.origin, key, message)
    }

    fn map(&mut self, prefix: &str, m: &Mapping) -> Result<(), SceneError> {
        for (k, v) in m {
            let Some(k) = k.as_str() else {
                let at = if prefix.is_empty() {
                    ROS_PARAMS
                } else {
                    prefix
                };
                return Err(self.err(at, format!("key {} is not a string", short(k))));
            };
            let name = if prefix.is_empty() {
                k.to_string()
            } else {
                format!("{prefix}.{k}")
            };
            if let Some(d) = descriptor(&name) {
                let value = scalar(v).map_err(|w| {
                    self.err(&name, format!("expected {}, got {w}", d.kind.expected()))
                })?;
                let value = d.check(&value).map_err(|m| self.err(&name, m))?;
                self.mark_seen(&name)?;
                (d.set)(&mut self.scene, &value);
            } else if name == "grains" {
                self.mark_seen(&name)?;
                self.scene.grains = Some(self.grains(v)?);
            } else if let Value::Mapping(sub) = v {
                self.map(&name, sub)?;
            } else if descriptors().iter().any(|d| d.section() == name) {
                return Err(self.err(
                    &name,
                    format!("is a section; expected a map of its keys, got {}", what(v)),
                ));
            } else {
                return Err(self.err(&name, unknown_key_message(&name)));
            }
        }
        Ok(())
    }

    fn mark_seen(&mut self, name: &str) -> Result<(), SceneError> {
        if self.seen.insert(name.to_string()) {
            Ok(())
        } else {
            Err(self.err(
                name,
                "is given twice (nested and dotted forms name the same key)",
            ))
        }
    }

    fn grains(&self, v: &Value) -> Result<Vec<GrainSpec>, SceneError> {
        let Value::Sequence(items) = v else {
            return Err(self.err(
                "grains",
                format!(
                    "expected a list of grains (`- {{x_mm: 0, z_mm: 1, diameter_mm: 0.5}}`), got {}",
                    what(v)
                ),
            ));
        };
        let names: Vec<&str> = grain_fields().iter().map(|f| f.name).collect();
        let mut out = Vec::with_capacity(items.len());
        for (i, item) in items.iter().enumerate() {
            let Value::Mapping(m) = item else {
                return Err(self.err(
                    &format!("grains[{i}]"),
                    format!("expected a map of grain fields, got {}", what(item)),
                ));
            };
            let mut g = GrainSpec::at(0.0, 0.0, 0.0);
            let mut given = HashSet::new();
            for (k, v) in m {
                let k = short(k);
                let key = format!("grains[{i}].{k}");
                let Some(f) = grain_fields().iter().find(|f| f.name == k) else {
                    let hint = closest(&k, &names)
                        .map(|c| format!("did you mean `grains[{i}].{c}`?"))
                        .unwrap_or_else(|| format!("the fields are {}", names.join(", ")));
                    return Err(self.err(&key, format!("unknown field; {hint}")));
                };
                let value = scalar(v).map_err(|w| {
                    self.err(&key, format!("expected {}, got {w}", f.kind.expected()))
                })?;
                let value = check_value(f.kind, super::ParamRange::ANY, &value)
                    .map_err(|m| self.err(&key, m))?;
                (f.set)(&mut g, &value);
                given.insert(f.name);
            }
            if let Some(f) = grain_fields()
                .iter()
                .find(|f| f.required && !given.contains(f.name))
            {
                return Err(self.err(&format!("grains[{i}].{}", f.name), "is required"));
            }
            out.push(g);
        }
        Ok(out)
    }
}

/// Writes `scene` as a parameter file: table order, one map per section, units as
/// comments.
pub(super) fn emit(scene: &Scene) -> String {
    let mut out = format!("{}:\n  {ROS_PARAMS}:\n", yaml_key(&scene.node_name));
    let mut section = "";
    for d in descriptors() {
        if !(d.explicit)(scene) {
            continue;
        }
        let (sec, leaf) = d.name.rsplit_once('.').unwrap_or(("", d.name));
        if sec != section {
            if !sec.is_empty() {
                out.push_str(&format!("    {sec}:\n"));
            }
            section = sec;
        }
        let indent = if sec.is_empty() { "    " } else { "      " };
        let value = match (d.get)(scene) {
            ParamValue::String(s) => yaml_string(&s),
            v => v.to_string(),
        };
        let unit = if d.unit.is_empty() {
            String::new()
        } else {
            format!("  # {}", d.unit)
        };
        out.push_str(&format!("{indent}{leaf}: {value}{unit}\n"));
    }
    if let Some(list) = &scene.grains {
        out.push_str("    grains:\n");
        for g in list {
            let fields: Vec<String> = grain_fields()
                .iter()
                .filter(|f| {
                    f.required
                        || !matches!(
                            (f.get)(g),
                            ParamValue::Double(0.0) | ParamValue::Bool(false)
                        )
                })
                .map(|f| format!("{}: {}", f.name, (f.get)(g)))
                .collect();
            out.push_str(&format!("      - {{{}}}\n", fields.join(", ")));
        }
    }
    out
}

fn yaml_key(s: &str) -> String {
    if s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
        s.to_string()
    } else {
        yaml_string(s)
    }
}

/// A double-quoted YAML string; JSON's escapes are valid YAML.
fn yaml_string(s: &str) -> String {
    serde_json::to_string(s).unwrap_or_else(|_| format!("{s:?}"))
}
