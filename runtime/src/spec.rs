//! The YAML graph format (`dataflow.yml`): plain serde data, unknown fields rejected, plus a
//! [`SourceMap`] from YAML paths to line:col so that every later error can point at the text.
//!
//! ```yaml
//! nodes:
//!   - id: camera                    # unique, no '/'
//!     path: .venv/bin/python        # an external program ...
//!     args: [-m, sim_bridge, node]
//!     build: bash scripts/setup-python.sh   # run once before the graph starts, cached
//!     env: {PYTHONPATH: python}
//!     outputs: [rgb: Image, depth: DepthImage]   # typed outputs of an external node
//!   - id: seg
//!     operator: segmentation        # ... or a built-in operator
//!     config: {backend: sim}        # the operator's typed parameters
//!     inputs:
//!       rgb: camera/rgb             # short form
//!       depth: {source: camera/depth, queue_size: 2, drop: oldest}
//!     deploy: {machine: local}
//! ```

use std::collections::BTreeMap;
use std::fmt;
use std::path::PathBuf;

use serde::Deserialize;
use serde::de::{self, Deserializer, MapAccess, SeqAccess, Visitor};

/// A whole graph file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraphSpec {
    /// Prefix of every transport key (`<namespace>/<node>/<output>`). Default "dataflow".
    #[serde(default)]
    pub namespace: Option<String>,
    pub nodes: Vec<NodeSpec>,
    /// Zenoh settings for edges to external or remote nodes.
    #[serde(default)]
    pub zenoh: ZenohSpec,
}

/// Zenoh settings. Loopback only unless the user says otherwise.
#[derive(Debug, Clone, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct ZenohSpec {
    /// Endpoints the supervisor's router listens on. Default `tcp/127.0.0.1:<free port>`.
    #[serde(default)]
    pub listen: Vec<String>,
    /// Further routers or peers to connect to (other machines).
    #[serde(default)]
    pub connect: Vec<String>,
}

/// One node, as written. Turned into a resolved node by validation.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeSpec {
    pub id: String,
    /// A built-in Rust operator by name.
    #[serde(default)]
    pub operator: Option<String>,
    /// An external program (relative paths are relative to the graph file's folder).
    #[serde(default)]
    pub path: Option<String>,
    #[serde(default)]
    pub args: Vec<String>,
    #[serde(default)]
    pub config: Option<yaml_serde::Value>,
    /// External nodes: a JSON schema of `config:` that `check` validates it with (relative to
    /// the folder the nodes run in); default `<path>.schema.json` beside the program, if any.
    #[serde(default)]
    pub config_schema: Option<String>,
    #[serde(default)]
    pub inputs: BTreeMap<String, InputSpec>,
    #[serde(default)]
    pub outputs: Vec<OutputSpec>,
    #[serde(default)]
    pub env: BTreeMap<String, String>,
    #[serde(default)]
    pub build: Option<BuildSpec>,
    #[serde(default)]
    pub deploy: Option<DeploySpec>,
}

/// Set-up commands, run once (through `sh -c`) and cached by their text.
#[derive(Debug, Clone, PartialEq)]
pub struct BuildSpec(pub Vec<String>);

impl<'de> Deserialize<'de> for BuildSpec {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = BuildSpec;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a shell command or a list of shell commands")
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<BuildSpec, E> {
                Ok(BuildSpec(vec![v.to_string()]))
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<BuildSpec, A::Error> {
                let mut out = Vec::new();
                while let Some(s) = seq.next_element::<String>()? {
                    out.push(s);
                }
                Ok(BuildSpec(out))
            }
        }
        d.deserialize_any(V)
    }
}

/// Where a node runs: `local` (the default) is the machine of `dataflow run` (or the name it
/// is given with `run --machine`); any other name is the machine of the `dataflow daemon
/// --machine NAME` that runs the node (`crate::remote`).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DeploySpec {
    pub machine: String,
}

/// What to do when an input's queue is full.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DropPolicy {
    /// Never drop: the producer waits (lossless; the default).
    #[default]
    Block,
    /// Drop the oldest queued message to make room.
    Oldest,
}

/// An input: `name: node/output` or `name: {source: node/output, queue_size: N, drop: ...}`.
#[derive(Debug, Clone, PartialEq)]
pub struct InputSpec {
    pub source: String,
    pub queue_size: Option<usize>,
    pub drop: DropPolicy,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct LongInput {
    source: String,
    #[serde(default)]
    queue_size: Option<usize>,
    #[serde(default)]
    drop: DropPolicy,
}

impl<'de> Deserialize<'de> for InputSpec {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = InputSpec;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("`node/output` or {source: node/output, queue_size: N, drop: block|oldest}")
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<InputSpec, E> {
                Ok(InputSpec { source: v.to_string(), queue_size: None, drop: DropPolicy::Block })
            }
            fn visit_map<A: MapAccess<'de>>(self, map: A) -> Result<InputSpec, A::Error> {
                let l = LongInput::deserialize(de::value::MapAccessDeserializer::new(map))?;
                Ok(InputSpec { source: l.source, queue_size: l.queue_size, drop: l.drop })
            }
        }
        d.deserialize_any(V)
    }
}

/// An output: `name`, or `name: Kind` to declare its message kind (for external nodes).
#[derive(Debug, Clone, PartialEq)]
pub struct OutputSpec {
    pub name: String,
    pub kind: Option<String>,
}

impl<'de> Deserialize<'de> for OutputSpec {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = OutputSpec;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("an output name, or `name: MessageKind`")
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<OutputSpec, E> {
                Ok(OutputSpec { name: v.to_string(), kind: None })
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<OutputSpec, A::Error> {
                let (name, kind): (String, String) = map
                    .next_entry()?
                    .ok_or_else(|| de::Error::custom("empty output mapping, expected `name: MessageKind`"))?;
                if map.next_key::<String>()?.is_some() {
                    return Err(de::Error::custom("an output mapping has exactly one entry: `name: MessageKind`"));
                }
                Ok(OutputSpec { name, kind: Some(kind) })
            }
        }
        d.deserialize_any(V)
    }
}

/// A position in a graph file: 1-based line and column. `file` 0 is the file being read;
/// others number the files that extend it (see `plan::Diagnostics`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Pos {
    pub line: usize,
    pub col: usize,
    pub file: u16,
}

impl Pos {
    /// Line 1, column 1 of the file being read.
    pub const START: Pos = Pos { line: 1, col: 1, file: 0 };

    pub fn at(line: usize, col: usize) -> Pos {
        Pos { line, col, file: 0 }
    }
}

/// Positions of YAML keys and values by path, e.g. `nodes[2].inputs.rgb`.
#[derive(Debug, Default, Clone)]
pub struct SourceMap {
    /// Path -> position of the value (for mapping entries: of the value after the key).
    values: BTreeMap<String, Pos>,
    /// Path -> position of the key of a mapping entry.
    keys: BTreeMap<String, Pos>,
}

impl SourceMap {
    /// Builds the map with saphyr's event parser. Returns an empty map if the text is not valid
    /// YAML (the serde pass reports that error with its own location).
    pub fn build(text: &str) -> SourceMap {
        use saphyr_parser::{Event, Parser};
        enum Frame {
            Seq { path: String, next: usize },
            Map { path: String, key: Option<String> },
        }
        let mut map = SourceMap::default();
        let mut stack: Vec<Frame> = Vec::new();
        // The path of the value that the next event starts.
        fn next_path(stack: &mut [Frame]) -> (String, bool) {
            match stack.last_mut() {
                None => (String::new(), false),
                Some(Frame::Seq { path, next }) => {
                    let p = format!("{path}[{next}]");
                    *next += 1;
                    (p, false)
                }
                Some(Frame::Map { path, key }) => match key.take() {
                    // Expecting a key: the event is the key itself.
                    None => (path.clone(), true),
                    Some(k) => (if path.is_empty() { k } else { format!("{path}.{k}") }, false),
                },
            }
        }
        for item in Parser::new_from_str(text) {
            let Ok((event, span)) = item else { return map };
            let pos = Pos::at(span.start.line(), span.start.col() + 1);
            match event {
                Event::Scalar(value, ..) => {
                    let (path, is_key) = next_path(&mut stack);
                    if is_key {
                        let full = if path.is_empty() { value.to_string() } else { format!("{path}.{value}") };
                        map.keys.insert(full, pos);
                        if let Some(Frame::Map { key, .. }) = stack.last_mut() {
                            *key = Some(value.to_string());
                        }
                    } else {
                        map.values.insert(path, pos);
                    }
                }
                Event::SequenceStart(..) => {
                    let (path, _) = next_path(&mut stack);
                    map.values.insert(path.clone(), pos);
                    stack.push(Frame::Seq { path, next: 0 });
                }
                Event::MappingStart(..) => {
                    let (path, _) = next_path(&mut stack);
                    map.values.insert(path.clone(), pos);
                    stack.push(Frame::Map { path, key: None });
                }
                Event::SequenceEnd | Event::MappingEnd => {
                    stack.pop();
                }
                Event::Alias(..) => {
                    let _ = next_path(&mut stack);
                }
                _ => {}
            }
        }
        map
    }

    /// Position of the value at `path`, else of its key, else of the nearest enclosing path.
    pub fn value(&self, path: &str) -> Pos {
        let mut p = path.to_string();
        loop {
            if let Some(pos) = self.values.get(&p).or_else(|| self.keys.get(&p)) {
                return *pos;
            }
            match p.rfind(['.', '[']) {
                Some(i) => p.truncate(i),
                None => return Pos::START,
            }
        }
    }

    /// Position of the key of the mapping entry at `path` (falls back to the value).
    pub fn key(&self, path: &str) -> Pos {
        self.keys.get(path).copied().unwrap_or_else(|| self.value(path))
    }

    /// The same positions, as positions in file number `file`.
    pub fn in_file(mut self, file: u16) -> SourceMap {
        for pos in self.values.values_mut().chain(self.keys.values_mut()) {
            pos.file = file;
        }
        self
    }

    /// The positions of everything but the nodes (`namespace`, `zenoh`, `nodes` itself).
    pub fn without_nodes(&self) -> SourceMap {
        let keep = |m: &BTreeMap<String, Pos>| {
            m.iter().filter(|(p, _)| !p.starts_with("nodes[")).map(|(p, v)| (p.clone(), *v)).collect()
        };
        SourceMap { values: keep(&self.values), keys: keep(&self.keys) }
    }

    /// Copies the positions of `nodes[from]` of `other` into this map as those of `nodes[to]`.
    pub fn copy_node(&mut self, other: &SourceMap, from: usize, to: usize) {
        let (old, new) = (format!("nodes[{from}]"), format!("nodes[{to}]"));
        let moved = |m: &BTreeMap<String, Pos>| -> Vec<(String, Pos)> {
            m.iter()
                .filter_map(|(p, v)| {
                    p.strip_prefix(&old)
                        .filter(|rest| rest.is_empty() || rest.starts_with('.'))
                        .map(|rest| (format!("{new}{rest}"), *v))
                })
                .collect()
        };
        self.values.extend(moved(&other.values));
        self.keys.extend(moved(&other.keys));
    }
}

/// A parse failure with its location.
#[derive(Debug, Clone)]
pub struct ParseFailure {
    pub pos: Option<Pos>,
    pub message: String,
}

/// Parses a graph file's text.
pub fn parse(text: &str) -> Result<(GraphSpec, SourceMap), ParseFailure> {
    match yaml_serde::from_str::<GraphSpec>(text) {
        Ok(spec) => Ok((spec, SourceMap::build(text))),
        Err(e) => {
            Err(ParseFailure { pos: e.location().map(|l| Pos::at(l.line(), l.column())), message: e.to_string() })
        }
    }
}

/// A graph file that is another graph with changes (an ablation, a smaller run, another
/// sensor source):
///
/// ```yaml
/// extends: ours.yml                 # relative to this file's folder
/// remove: [heatmap]                 # nodes of that graph to drop
/// nodes:                            # a node with an id of that graph replaces it (in place);
///   - id: sim                       # a new id adds a node
///     operator: recorded-sensors
///     config: {recording: recordings/open_cabinet_t0_320x180.mcap}
/// set:                              # the same strings as `--set`, applied before the command line's
///   - "sampler.sampler.alpha={fixed: 0}"
/// deploy:                           # machines: node id -> machine, `*` for every node not named
///   sim: robot
///   "*": server
/// ```
///
/// Removals, then nodes, then machines, then `set`, nearest the extended file first. The graph runs as the
/// extended file does (every node's working directory, and relative paths in configs, are that
/// file's folder). Chains are allowed, cycles are refused.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraphExtension {
    pub extends: PathBuf,
    #[serde(default)]
    pub remove: Vec<String>,
    #[serde(default)]
    pub nodes: Vec<NodeSpec>,
    #[serde(default)]
    pub set: Vec<String>,
    /// Where nodes run: node id -> machine (`deploy: {machine: ...}` of each), `*` for every
    /// node the map does not name. Applied after `remove` and `nodes`.
    #[serde(default)]
    pub deploy: std::collections::BTreeMap<String, String>,
}

/// A graph file: a whole graph, or an extension of another graph file.
#[derive(Debug, Clone)]
pub enum GraphFile {
    Graph(GraphSpec),
    Extension(GraphExtension),
}

/// Parses a graph file's text as a graph or, when it has `extends:`, as an extension; with the
/// positions of its keys and values.
pub fn parse_file(text: &str) -> Result<(GraphFile, SourceMap), ParseFailure> {
    let is_extension = matches!(
        yaml_serde::from_str::<yaml_serde::Value>(text),
        Ok(yaml_serde::Value::Mapping(top)) if top.contains_key("extends")
    );
    if !is_extension {
        return parse(text).map(|(spec, map)| (GraphFile::Graph(spec), map));
    }
    match yaml_serde::from_str::<GraphExtension>(text) {
        Ok(ext) => Ok((GraphFile::Extension(ext), SourceMap::build(text))),
        Err(e) => Err(ParseFailure {
            pos: e.location().map(|l| Pos::at(l.line(), l.column())),
            message: format!("invalid graph extension (keys: extends, remove, nodes, set): {e}"),
        }),
    }
}

/// Converts a YAML config value to JSON for the operator's typed config.
pub fn yaml_to_json(v: &yaml_serde::Value) -> Result<serde_json::Value, String> {
    serde_json::to_value(v).map_err(|e| format!("config is not representable as JSON: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEXT: &str = "nodes:\n  - id: a\n    operator: test-source\n  - id: b\n    operator: test-sink\n    inputs:\n      value: a/value\n      other: {source: a/x, queue_size: 3, drop: oldest}\n";

    #[test]
    fn parses_short_and_long_inputs_and_locates_them() {
        let (spec, map) = parse(TEXT).unwrap();
        assert_eq!(spec.nodes.len(), 2);
        let b = &spec.nodes[1];
        assert_eq!(b.inputs["value"].source, "a/value");
        assert_eq!(
            b.inputs["other"],
            InputSpec { source: "a/x".into(), queue_size: Some(3), drop: DropPolicy::Oldest }
        );
        assert_eq!(map.value("nodes[1].inputs.value"), Pos::at(7, 14));
        assert_eq!(map.key("nodes[1].inputs.value"), Pos::at(7, 7));
        assert_eq!(map.value("nodes[0].id"), Pos::at(2, 9));
        assert_eq!(map.value("nodes[1].inputs.missing"), Pos::at(7, 7), "falls back to the enclosing mapping");
    }

    #[test]
    fn unknown_fields_and_syntax_errors_have_locations() {
        let e = parse("nodes:\n  - id: a\n    operatr: x\n").unwrap_err();
        assert!(e.message.contains("unknown field `operatr`"), "{}", e.message);
        assert_eq!(e.pos.map(|p| p.line), Some(3));
        let e = parse("nodes:\n  - id: [a\n").unwrap_err();
        assert!(e.pos.is_some(), "{e:?}");
    }

    #[test]
    fn graph_files_are_graphs_or_extensions() {
        let (file, _) = parse_file(TEXT).unwrap();
        assert!(matches!(file, GraphFile::Graph(g) if g.nodes.len() == 2));
        let (file, map) = parse_file("extends: base.yml\nremove: [b]\nset: [\"a.count=3\"]\n").unwrap();
        let GraphFile::Extension(ext) = file else { panic!("not an extension") };
        assert_eq!(
            (ext.extends, ext.remove, ext.set),
            (PathBuf::from("base.yml"), vec!["b".to_string()], vec!["a.count=3".to_string()])
        );
        assert_eq!(map.value("remove[0]"), Pos::at(2, 10));
        let e = parse_file("extends: base.yml\nsett: []\n").unwrap_err();
        assert!(e.message.starts_with("invalid graph extension") && e.pos.map(|p| p.line) == Some(2), "{e:?}");
    }

    #[test]
    fn typed_outputs_parse() {
        let (spec, _) = parse("nodes:\n  - id: cam\n    path: x\n    outputs: [rgb: Image, depth]\n").unwrap();
        assert_eq!(spec.nodes[0].outputs[0], OutputSpec { name: "rgb".into(), kind: Some("Image".into()) });
        assert_eq!(spec.nodes[0].outputs[1].kind, None);
    }
}
