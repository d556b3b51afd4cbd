//! Validation: turns a parsed [`GraphSpec`] into a resolved [`Plan`] (every input bound to a
//! producer's output, every port typed where the types are known, transports chosen), or into
//! diagnostics that name file:line:col, what was found and what was expected.
//!
//! The plan is plain data: the supervisor writes it to the run folder as JSON and each node
//! process reads its own part, so every process agrees on keys, kinds and queue sizes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use dataflow_api::Registry;
use dataflow_api::message::{kind_by_id, kind_by_name};
use serde::{Deserialize, Serialize};

use crate::spec::{self, DropPolicy, GraphSpec, Pos, SourceMap};

/// One problem in a graph file.
#[derive(Debug, Clone, PartialEq)]
pub struct Diagnostic {
    pub pos: Pos,
    pub message: String,
}

/// Diagnostics of one file, printable as `file:line:col: error: message` lines. A position in
/// file `k > 0` is in `extensions[k - 1]`: the graph files whose `nodes:` edited this one.
#[derive(Debug, Clone)]
pub struct Diagnostics {
    pub file: PathBuf,
    pub extensions: Vec<PathBuf>,
    pub items: Vec<Diagnostic>,
}

impl Diagnostics {
    fn of(file: &Path, items: Vec<Diagnostic>) -> Diagnostics {
        Diagnostics { file: file.to_path_buf(), extensions: Vec::new(), items }
    }

    /// The file a position is in.
    pub fn file_of(&self, pos: Pos) -> &Path {
        match pos.file {
            0 => &self.file,
            k => self.extensions.get(k as usize - 1).map_or(&self.file, |p| p),
        }
    }
}

impl std::fmt::Display for Diagnostics {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for d in &self.items {
            writeln!(f, "{}:{}:{}: error: {}", self.file_of(d.pos).display(), d.pos.line, d.pos.col, d.message)?;
        }
        Ok(())
    }
}

impl std::error::Error for Diagnostics {}

/// How an edge travels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Transport {
    /// iceoryx2 shared memory (built-in producer and built-in consumer on this machine).
    Iceoryx2,
    /// Zenoh (an external program on either end).
    Zenoh,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum NodeKind {
    Operator { name: String },
    External { path: String, args: Vec<String> },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanInput {
    pub name: String,
    pub producer: String,
    pub output: String,
    /// Message kind id, when known on either end.
    pub kind: Option<u16>,
    pub queue_size: usize,
    pub drop: DropPolicy,
    pub transport: Transport,
    /// Whether the producer is in this node's cycle (strongly connected component).
    pub in_cycle: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanOutput {
    pub name: String,
    pub kind: Option<u16>,
    /// Published on iceoryx2 (built-in producers always are: the recorder reads it there).
    pub iceoryx2: bool,
    /// Published on Zenoh too (external consumers, or an external producer).
    pub zenoh: bool,
    /// Number of node inputs bound to this output.
    pub consumers: usize,
    /// Largest queue among the consumers' inputs.
    pub max_queue: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanNode {
    pub id: String,
    pub kind: NodeKind,
    /// The node's `config:` as JSON (`null` if none): the operator's typed parameters, or
    /// `DATAFLOW_CONFIG` for an external program.
    pub config: serde_json::Value,
    pub inputs: Vec<PlanInput>,
    pub outputs: Vec<PlanOutput>,
    pub env: BTreeMap<String, String>,
    pub build: Vec<String>,
    pub machine: String,
}

impl PlanNode {
    pub fn is_source(&self) -> bool {
        self.inputs.is_empty()
    }
    pub fn is_external(&self) -> bool {
        matches!(self.kind, NodeKind::External { .. })
    }
    pub fn output(&self, name: &str) -> Option<&PlanOutput> {
        self.outputs.iter().find(|o| o.name == name)
    }
}

/// A validated graph.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    pub namespace: String,
    /// Folder of the graph file: relative paths in it are relative to this.
    pub base_dir: PathBuf,
    pub nodes: Vec<PlanNode>,
    pub zenoh_listen: Vec<String>,
    pub zenoh_connect: Vec<String>,
}

impl Plan {
    pub fn node(&self, id: &str) -> Option<&PlanNode> {
        self.nodes.iter().find(|n| n.id == id)
    }
    /// Transport key of an output: `<namespace>/<node>/<output>`.
    pub fn key(&self, node: &str, output: &str) -> String {
        format!("{}/{}/{}", self.namespace, node, output)
    }
    /// Whether any edge uses Zenoh (so the supervisor must start its router).
    pub fn uses_zenoh(&self) -> bool {
        self.nodes.iter().any(|n| n.outputs.iter().any(|o| o.zenoh))
    }
}

/// Default queue of an input: deep enough that the default `block` policy rarely waits.
pub const DEFAULT_QUEUE: usize = 16;

fn valid_id(id: &str) -> Result<(), String> {
    if id.is_empty() {
        return Err("empty id, expected letters, digits, `_` or `-`".into());
    }
    if id.contains('/') {
        return Err(format!(
            "id `{id}` contains `/`, which separates node and output in inputs; expected letters, digits, `_` or `-`"
        ));
    }
    if let Some(c) = id.chars().find(|c| !(c.is_ascii_alphanumeric() || *c == '_' || *c == '-')) {
        return Err(format!("id `{id}` contains `{c}`, expected letters, digits, `_` or `-`"));
    }
    Ok(())
}

/// Reads, parses and validates a graph file.
pub fn load(file: &Path, registry: &Registry) -> Result<Plan, Diagnostics> {
    load_with_overrides(file, registry, &[])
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
/// ```
///
/// Removals, then nodes, then `set`, nearest the extended file first. The graph runs as the
/// extended file does (every node's working directory, and relative paths in configs, are that
/// file's folder). Chains are allowed, cycles are refused.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct GraphExtension {
    extends: PathBuf,
    #[serde(default)]
    remove: Vec<String>,
    #[serde(default)]
    nodes: Vec<spec::NodeSpec>,
    #[serde(default)]
    set: Vec<String>,
}

/// The node changes of one extension file, with its positions (for diagnostics).
struct NodeEdits {
    file: PathBuf,
    map: SourceMap,
    remove: Vec<String>,
    nodes: Vec<spec::NodeSpec>,
}

/// Where a node of the edited graph was written: the extended file's node `i`, or node `j`
/// of extension `e`.
#[derive(Clone, Copy)]
enum Origin {
    Base(usize),
    Edit { e: usize, j: usize },
}

/// Applies the extensions' removals and nodes to the extended graph; returns the positions of
/// the result (each node where it was written).
fn apply_node_edits(spec: &mut GraphSpec, map: &SourceMap, edits: &[NodeEdits]) -> Result<SourceMap, Vec<Diagnostic>> {
    // Extension `e`'s positions are in file `e + 1` (`Diagnostics::extensions`).
    let maps: Vec<SourceMap> =
        edits.iter().enumerate().map(|(e, edit)| edit.map.clone().in_file(e as u16 + 1)).collect();
    let mut origins: Vec<Origin> = (0..spec.nodes.len()).map(Origin::Base).collect();
    let mut errs = Vec::new();
    for (e, edit) in edits.iter().enumerate() {
        for (r, id) in edit.remove.iter().enumerate() {
            let pos = maps[e].value(&format!("remove[{r}]"));
            if edit.nodes.iter().any(|n| &n.id == id) {
                errs.push(Diagnostic { pos, message: format!("node `{id}` is both removed and given under `nodes`") });
                continue;
            }
            match spec.nodes.iter().position(|n| &n.id == id) {
                Some(k) => {
                    spec.nodes.remove(k);
                    origins.remove(k);
                }
                None => errs
                    .push(Diagnostic { pos, message: format!("no node `{id}` to remove; nodes: {}", node_ids(spec)) }),
            }
        }
        for (j, node) in edit.nodes.iter().enumerate() {
            match spec.nodes.iter().position(|n| n.id == node.id) {
                Some(k) => {
                    spec.nodes[k] = node.clone();
                    origins[k] = Origin::Edit { e, j };
                }
                None => {
                    spec.nodes.push(node.clone());
                    origins.push(Origin::Edit { e, j });
                }
            }
        }
    }
    if !errs.is_empty() {
        return Err(errs);
    }
    let mut merged = map.without_nodes();
    for (k, origin) in origins.iter().enumerate() {
        match *origin {
            Origin::Base(i) => merged.copy_node(map, i, k),
            Origin::Edit { e, j } => merged.copy_node(&maps[e], j, k),
        }
    }
    Ok(merged)
}

/// A `--set`-style override and where it came from (for diagnostics).
struct Override {
    text: String,
    origin: Option<PathBuf>,
}

/// Reads a graph file, applies `--set node.key[.key...]=value` overrides to node configs
/// (values are YAML: `3`, `true`, `openai`, `{a: 1}`), then validates the result. A file with
/// `extends:` is loaded as the graph it extends with its `set:` overrides (see
/// [`GraphExtension`]).
pub fn load_with_overrides(file: &Path, registry: &Registry, overrides: &[String]) -> Result<Plan, Diagnostics> {
    let overrides: Vec<Override> = overrides.iter().map(|o| Override { text: o.clone(), origin: None }).collect();
    load_inner(file, registry, overrides, Vec::new(), &mut Vec::new())
}

fn load_inner(
    file: &Path,
    registry: &Registry,
    overrides: Vec<Override>,
    edits: Vec<NodeEdits>,
    chain: &mut Vec<PathBuf>,
) -> Result<Plan, Diagnostics> {
    let text = std::fs::read_to_string(file).map_err(|e| {
        Diagnostics::of(file, vec![Diagnostic { pos: Pos::START, message: format!("cannot read the graph file: {e}") }])
    })?;
    let base_dir =
        file.parent().map(|p| if p.as_os_str().is_empty() { Path::new(".") } else { p }).unwrap_or(Path::new("."));
    let base_dir = base_dir.canonicalize().unwrap_or_else(|_| base_dir.to_path_buf());
    let fail = |items| Diagnostics::of(file, items);
    let at_start = |message: String| fail(vec![Diagnostic { pos: Pos::START, message }]);
    if let Ok(yaml_serde::Value::Mapping(top)) = yaml_serde::from_str::<yaml_serde::Value>(&text)
        && top.contains_key("extends")
    {
        let ext: GraphExtension = yaml_serde::from_str(&text).map_err(|e| {
            let pos = e.location().map(|l| Pos::at(l.line(), l.column())).unwrap_or(Pos::START);
            fail(vec![Diagnostic {
                pos,
                message: format!("invalid graph extension (keys: extends, remove, nodes, set): {e}"),
            }])
        })?;
        let me = file.canonicalize().unwrap_or_else(|_| file.to_path_buf());
        if chain.contains(&me) {
            return Err(at_start(format!(
                "`extends` forms a cycle: {}",
                chain.iter().chain([&me]).map(|p| p.display().to_string()).collect::<Vec<_>>().join(" -> ")
            )));
        }
        chain.push(me);
        let parent = base_dir.join(&ext.extends);
        if !parent.is_file() {
            return Err(at_start(format!(
                "`extends: {}`: no such graph file ({})",
                ext.extends.display(),
                parent.display()
            )));
        }
        let mut all: Vec<Override> =
            ext.set.into_iter().map(|text| Override { text, origin: Some(file.to_path_buf()) }).collect();
        all.extend(overrides);
        let mut all_edits = Vec::new();
        if !ext.remove.is_empty() || !ext.nodes.is_empty() {
            all_edits.push(NodeEdits {
                file: file.to_path_buf(),
                map: SourceMap::build(&text),
                remove: ext.remove,
                nodes: ext.nodes,
            });
        }
        all_edits.extend(edits);
        return load_inner(&parent, registry, all, all_edits, chain);
    }
    let (mut spec, base_map) = spec::parse(&text).map_err(|f| {
        fail(vec![Diagnostic { pos: f.pos.unwrap_or(Pos::START), message: format!("invalid graph: {}", f.message) }])
    })?;
    let fail = |items| Diagnostics {
        file: file.to_path_buf(),
        extensions: edits.iter().map(|e| e.file.clone()).collect(),
        items,
    };
    let map = apply_node_edits(&mut spec, &base_map, &edits).map_err(fail)?;
    let mut errs = Vec::new();
    for o in &overrides {
        if let Err((node_index, m)) = apply_override(&mut spec, &o.text) {
            let pos = node_index.map(|i| map.value(&format!("nodes[{i}].config"))).unwrap_or(Pos::START);
            let what = match &o.origin {
                None => format!("--set `{}`", o.text),
                Some(f) => format!("`set: {}` of {}", o.text, f.display()),
            };
            errs.push(Diagnostic { pos, message: format!("{what}: {m}") });
        }
    }
    if !errs.is_empty() {
        return Err(fail(errs));
    }
    validate(&spec, &map, &base_dir, registry).map_err(fail)
}

/// The graph's node ids, for messages.
fn node_ids(spec: &GraphSpec) -> String {
    spec.nodes.iter().map(|n| n.id.as_str()).collect::<Vec<_>>().join(", ")
}

/// Sets one config value: `node.key.subkey=value`.
fn apply_override(spec: &mut GraphSpec, o: &str) -> Result<(), (Option<usize>, String)> {
    let (path, value) = o.split_once('=').ok_or((None, "expected node.key=value".to_string()))?;
    let mut keys = path.split('.');
    let node_id = keys.next().unwrap_or("");
    let keys: Vec<&str> = keys.collect();
    let i = spec
        .nodes
        .iter()
        .position(|n| n.id == node_id)
        .ok_or_else(|| (None, format!("no node `{node_id}`; nodes: {}", node_ids(spec))))?;
    if keys.is_empty() || keys.iter().any(|k| k.is_empty()) {
        return Err((Some(i), "expected node.key=value (a config key after the node id)".into()));
    }
    let value: yaml_serde::Value =
        yaml_serde::from_str(value).map_err(|e| (Some(i), format!("value is not YAML: {e}")))?;
    let mut at = spec.nodes[i].config.get_or_insert_with(|| yaml_serde::Value::Mapping(Default::default()));
    for (depth, key) in keys.iter().enumerate() {
        let yaml_serde::Value::Mapping(m) = at else {
            return Err((Some(i), format!("`{}` is not a mapping", keys[..depth].join("."))));
        };
        let k = yaml_serde::Value::String(key.to_string());
        if depth + 1 == keys.len() {
            m.insert(k, value);
            return Ok(());
        }
        at = m.entry(k).or_insert_with(|| yaml_serde::Value::Mapping(Default::default()));
    }
    Ok(())
}

/// Parses and validates graph text.
pub fn validate_text(text: &str, base_dir: &Path, registry: &Registry) -> Result<Plan, Vec<Diagnostic>> {
    let (spec, map) = spec::parse(text).map_err(|f| {
        vec![Diagnostic { pos: f.pos.unwrap_or(Pos::START), message: format!("invalid graph: {}", f.message) }]
    })?;
    validate(&spec, &map, base_dir, registry)
}

struct Declared {
    kind: Option<u16>,
}

/// Validates a parsed spec. Collects every problem rather than stopping at the first.
pub fn validate(
    spec: &GraphSpec,
    map: &SourceMap,
    base_dir: &Path,
    registry: &Registry,
) -> Result<Plan, Vec<Diagnostic>> {
    let mut errs: Vec<Diagnostic> = Vec::new();
    let mut err = |pos: Pos, message: String| errs.push(Diagnostic { pos, message });

    if spec.nodes.is_empty() {
        err(map.value("nodes"), "the graph has no nodes, expected at least one".into());
    }

    // Pass 1: ids, kinds, ports.
    let mut seen: BTreeMap<&str, usize> = BTreeMap::new();
    let mut outputs: BTreeMap<(String, String), Declared> = BTreeMap::new();
    let mut node_inputs: Vec<Option<BTreeMap<String, Option<u16>>>> = Vec::new(); // None = accepts any input name
    let mut kinds: Vec<Option<NodeKind>> = Vec::new();
    let mut configs: Vec<serde_json::Value> = Vec::new();
    for (i, node) in spec.nodes.iter().enumerate() {
        let at = |field: &str| map.value(&format!("nodes[{i}].{field}"));
        if let Err(m) = valid_id(&node.id) {
            err(at("id"), m);
        }
        if let Some(first) = seen.insert(&node.id, i) {
            err(
                at("id"),
                format!(
                    "duplicate node id `{}`, first defined at line {}",
                    node.id,
                    map.value(&format!("nodes[{first}].id")).line
                ),
            );
        }
        let mut kind = None;
        let mut inputs_allowed = None;
        let config = match node.config.as_ref().map(spec::yaml_to_json).transpose() {
            Ok(c) => c.unwrap_or(serde_json::Value::Null),
            Err(m) => {
                err(at("config"), m);
                serde_json::Value::Null
            }
        };
        match (&node.operator, &node.path) {
            (Some(_), Some(_)) => {
                err(at("path"), format!("node `{}` has both `operator:` and `path:`, expected exactly one", node.id))
            }
            (None, None) => err(
                map.value(&format!("nodes[{i}]")),
                format!("node `{}` has neither `operator:` nor `path:`, expected exactly one", node.id),
            ),
            (Some(op), None) => match registry.get(op) {
                None => {
                    let names: Vec<_> = registry.names().collect();
                    err(at("operator"), format!("unknown operator `{op}`, expected one of: {}", names.join(", ")));
                }
                Some(desc) => {
                    match (desc.ports)(&config) {
                        Err(e) => err(at("config"), format!("bad config for operator `{op}`: {e}")),
                        Ok(ports) => {
                            for o in &ports.outputs {
                                outputs
                                    .insert((node.id.clone(), o.name.clone()), Declared { kind: o.kind.map(|k| k.id) });
                            }
                            for (j, o) in node.outputs.iter().enumerate() {
                                match ports.outputs.iter().find(|p| p.name == o.name) {
                                    None => err(
                                        map.value(&format!("nodes[{i}].outputs[{j}]")),
                                        format!(
                                            "operator `{op}` has no output `{}`, expected one of: {}",
                                            o.name,
                                            ports
                                                .outputs
                                                .iter()
                                                .map(|p| p.name.as_str())
                                                .collect::<Vec<_>>()
                                                .join(", ")
                                        ),
                                    ),
                                    Some(p) => {
                                        if let (Some(k), Some(pk)) = (&o.kind, p.kind)
                                            && k != pk.name
                                        {
                                            err(
                                                map.value(&format!("nodes[{i}].outputs[{j}]")),
                                                format!(
                                                    "output `{}` of operator `{op}` carries {}, not {k}",
                                                    o.name, pk.name
                                                ),
                                            );
                                        }
                                    }
                                }
                            }
                            inputs_allowed =
                                Some(ports.inputs.iter().map(|p| (p.name.clone(), p.kind.map(|k| k.id))).collect());
                        }
                    }
                    kind = Some(NodeKind::Operator { name: op.clone() });
                }
            },
            (None, Some(path)) => {
                for (j, o) in node.outputs.iter().enumerate() {
                    let k = match &o.kind {
                        None => None,
                        Some(name) => match kind_by_name(name) {
                            Some(k) => Some(k.id),
                            None => {
                                err(
                                    map.value(&format!("nodes[{i}].outputs[{j}]")),
                                    format!(
                                        "unknown message kind `{name}`, expected one of: {}",
                                        dataflow_api::message::kinds()
                                            .iter()
                                            .map(|k| k.name)
                                            .collect::<Vec<_>>()
                                            .join(", ")
                                    ),
                                );
                                None
                            }
                        },
                    };
                    if let Err(m) = valid_id(&o.name) {
                        err(map.value(&format!("nodes[{i}].outputs[{j}]")), format!("output name: {m}"));
                    }
                    outputs.insert((node.id.clone(), o.name.clone()), Declared { kind: k });
                }
                kind = Some(NodeKind::External { path: path.clone(), args: node.args.clone() });
            }
        }
        if let Some(d) = &node.deploy
            && d.machine != "local"
        {
            err(
                at("deploy.machine"),
                format!(
                    "deploy machine `{}`: this version runs every node on the local machine, expected `local`",
                    d.machine
                ),
            );
        }
        if node.operator.is_some() && !node.args.is_empty() {
            err(
                at("args"),
                format!("node `{}`: `args:` belongs to `path:` nodes; built-in operators take `config:`", node.id),
            );
        }
        kinds.push(kind);
        configs.push(config);
        node_inputs.push(inputs_allowed);
    }

    // Pass 2: inputs.
    let mut bound: Vec<Vec<PlanInput>> = vec![Vec::new(); spec.nodes.len()];
    for (i, node) in spec.nodes.iter().enumerate() {
        for (name, input) in &node.inputs {
            let vpos = map.value(&format!("nodes[{i}].inputs.{name}"));
            let kpos = map.key(&format!("nodes[{i}].inputs.{name}"));
            let expected_kind = match &node_inputs[i] {
                Some(allowed) => match allowed.get(name) {
                    None => {
                        let names: Vec<_> = allowed.keys().map(String::as_str).collect();
                        err(
                            kpos,
                            format!(
                                "operator `{}` has no input `{name}`, expected one of: {}",
                                node.operator.as_deref().unwrap_or("?"),
                                if names.is_empty() { "(none: it is a source)".to_string() } else { names.join(", ") }
                            ),
                        );
                        continue;
                    }
                    Some(k) => *k,
                },
                None => None,
            };
            let Some((producer, output)) = input.source.split_once('/') else {
                err(vpos, format!("input `{name}` = `{}`: expected `node/output`", input.source));
                continue;
            };
            let Some(&pi) = seen.get(producer) else {
                err(
                    vpos,
                    format!(
                        "input `{name}` names node `{producer}`, which does not exist; expected one of: {}",
                        node_ids(spec)
                    ),
                );
                continue;
            };
            let Some(declared) = outputs.get(&(producer.to_string(), output.to_string())) else {
                let outs: Vec<_> = outputs.keys().filter(|(n, _)| n == producer).map(|(_, o)| o.as_str()).collect();
                err(
                    vpos,
                    format!(
                        "input `{name}` names `{producer}/{output}`, but node `{producer}` has no output `{output}`; expected one of: {}",
                        if outs.is_empty() { "(it declares no outputs)".to_string() } else { outs.join(", ") }
                    ),
                );
                continue;
            };
            if let (Some(want), Some(have)) = (expected_kind, declared.kind)
                && want != have
            {
                let n = |id| kind_by_id(id).map(|k| k.name).unwrap_or("?");
                err(
                    vpos,
                    format!(
                        "port type mismatch: input `{}.{name}` expects {}, but `{producer}/{output}` carries {}",
                        node.id,
                        n(want),
                        n(have)
                    ),
                );
            }
            if input.queue_size == Some(0) {
                err(vpos, format!("input `{name}`: queue_size 0, expected at least 1"));
            }
            let either_external = spec.nodes[pi].path.is_some() || node.path.is_some();
            bound[i].push(PlanInput {
                name: name.clone(),
                producer: producer.to_string(),
                output: output.to_string(),
                kind: expected_kind.or(declared.kind),
                queue_size: input.queue_size.unwrap_or(DEFAULT_QUEUE),
                drop: input.drop,
                transport: if either_external { Transport::Zenoh } else { Transport::Iceoryx2 },
                in_cycle: false,
            });
        }
    }

    if !errs.is_empty() {
        return Err(errs);
    }

    // Cycles: a producer is "in the cycle" of a consumer when both are in one strongly
    // connected component.
    let index: BTreeMap<&str, usize> = spec.nodes.iter().enumerate().map(|(i, n)| (n.id.as_str(), i)).collect();
    let edges: Vec<Vec<usize>> = (0..spec.nodes.len())
        .map(|i| {
            bound
                .iter()
                .enumerate()
                .filter(|(_, ins)| ins.iter().any(|inp| index[inp.producer.as_str()] == i))
                .map(|(j, _)| j)
                .collect()
        })
        .collect();
    let scc = strongly_connected(&edges);
    for (i, ins) in bound.iter_mut().enumerate() {
        for inp in ins.iter_mut() {
            inp.in_cycle = scc[index[inp.producer.as_str()]] == scc[i];
        }
    }

    let nodes = spec
        .nodes
        .iter()
        .enumerate()
        .map(|(i, node)| {
            let kind = kinds[i].clone().expect("validated");
            let is_external = matches!(kind, NodeKind::External { .. });
            let mut outs: Vec<PlanOutput> = outputs
                .iter()
                .filter(|((n, _), _)| *n == node.id)
                .map(|((_, o), d)| {
                    let consumers: Vec<&PlanInput> =
                        bound.iter().flatten().filter(|inp| inp.producer == node.id && inp.output == *o).collect();
                    PlanOutput {
                        name: o.clone(),
                        kind: d.kind.or_else(|| consumers.iter().find_map(|c| c.kind)),
                        iceoryx2: !is_external,
                        zenoh: is_external || consumers.iter().any(|c| c.transport == Transport::Zenoh),
                        consumers: consumers.len(),
                        max_queue: consumers.iter().map(|c| c.queue_size).max().unwrap_or(DEFAULT_QUEUE),
                    }
                })
                .collect();
            outs.sort_by(|a, b| a.name.cmp(&b.name));
            PlanNode {
                id: node.id.clone(),
                kind,
                config: configs[i].clone(),
                inputs: bound[i].clone(),
                outputs: outs,
                env: node.env.clone(),
                build: node.build.clone().map(|b| b.0).unwrap_or_default(),
                machine: node.deploy.as_ref().map(|d| d.machine.clone()).unwrap_or_else(|| "local".into()),
            }
        })
        .collect();
    Ok(Plan {
        namespace: spec.namespace.clone().unwrap_or_else(|| "dataflow".into()),
        base_dir: base_dir.to_path_buf(),
        nodes,
        zenoh_listen: spec.zenoh.listen.clone(),
        zenoh_connect: spec.zenoh.connect.clone(),
    })
}

/// Tarjan's algorithm; returns the component id of every vertex.
fn strongly_connected(edges: &[Vec<usize>]) -> Vec<usize> {
    struct State<'a> {
        edges: &'a [Vec<usize>],
        index: Vec<Option<usize>>,
        low: Vec<usize>,
        on_stack: Vec<bool>,
        stack: Vec<usize>,
        next: usize,
        comp: Vec<usize>,
        ncomp: usize,
    }
    fn visit(s: &mut State, v: usize) {
        s.index[v] = Some(s.next);
        s.low[v] = s.next;
        s.next += 1;
        s.stack.push(v);
        s.on_stack[v] = true;
        for &w in &s.edges[v].clone() {
            match s.index[w] {
                None => {
                    visit(s, w);
                    s.low[v] = s.low[v].min(s.low[w]);
                }
                Some(iw) if s.on_stack[w] => s.low[v] = s.low[v].min(iw),
                _ => {}
            }
        }
        if Some(s.low[v]) == s.index[v] {
            while let Some(w) = s.stack.pop() {
                s.on_stack[w] = false;
                s.comp[w] = s.ncomp;
                if w == v {
                    break;
                }
            }
            s.ncomp += 1;
        }
    }
    let n = edges.len();
    let mut s = State {
        edges,
        index: vec![None; n],
        low: vec![0; n],
        on_stack: vec![false; n],
        stack: vec![],
        next: 0,
        comp: vec![0; n],
        ncomp: 0,
    };
    for v in 0..n {
        if s.index[v].is_none() {
            visit(&mut s, v);
        }
    }
    s.comp
}
