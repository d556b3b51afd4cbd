//! The resolved graph, [`Plan`], and how a graph file becomes one: [`load`] composes the file
//! ([`crate::compose`]: `extends`, node edits, `set:`, `--set`), validates it
//! ([`crate::validate`]: ids, operators, configs, ports, inputs, cycles) and then constructs every
//! built-in node once, as its process will ([`construct_builtins`]), so that `dataflow check`
//! reports everything `dataflow run` would find before starting a process. Diagnostics name
//! file:line:col, what was found and what was expected.
//!
//! The plan is plain data: the supervisor writes it to the run folder as JSON and each node
//! process reads its own part, so every process agrees on keys, kinds and queue sizes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use dataflow_api::Registry;
use serde::{Deserialize, Serialize};

use crate::spec::{DropPolicy, Pos, SourceMap};
pub use crate::validate::{validate, validate_text};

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
    pub(crate) fn of(file: &Path, items: Vec<Diagnostic>) -> Diagnostics {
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

/// Reads, composes, validates a graph file and constructs its built-in nodes.
pub fn load(file: &Path, registry: &Registry) -> Result<Plan, Diagnostics> {
    load_with_overrides(file, registry, &[])
}

/// [`load`] with `--set node.key[.key...]=value` overrides applied after the file's own.
pub fn load_with_overrides(file: &Path, registry: &Registry, overrides: &[String]) -> Result<Plan, Diagnostics> {
    let composed = crate::compose::compose(file, overrides)?;
    let plan = validate(&composed.spec, &composed.map, &composed.base_dir, registry)
        .map_err(|items| composed.diagnostics(items))?;
    let errs = construct_builtins(&plan, &composed.map, registry);
    if !errs.is_empty() {
        return Err(composed.diagnostics(errs));
    }
    Ok(plan)
}

/// Constructs (and drops) every built-in node's operator from its config, exactly as the node's
/// process will: what only construction can find (a file a config names, a robot model that
/// does not load) is reported here, at the node's config, before anything starts. `map` holds
/// the positions of the graph the plan was validated from (its nodes in the plan's order).
pub fn construct_builtins(plan: &Plan, map: &SourceMap, registry: &Registry) -> Vec<Diagnostic> {
    let mut errs = Vec::new();
    for (i, node) in plan.nodes.iter().enumerate() {
        let NodeKind::Operator { name } = &node.kind else { continue };
        let Some(desc) = registry.get(name) else { continue };
        // Relative paths in configs are relative to the graph's folder, as in the node process.
        let built = in_dir(&plan.base_dir, || (desc.build)(&node.config).map(drop));
        if let Err(e) = built {
            errs.push(crate::validate::config_diagnostic(map, i, name, &e));
        }
    }
    errs
}

/// Runs `f` with `dir` as the working directory (node processes run there), restoring it after.
fn in_dir<T>(dir: &Path, f: impl FnOnce() -> T) -> T {
    let before = std::env::current_dir().ok();
    // Most runs start in the graph's folder already: then nothing changes the process-wide
    // working directory.
    let moved = before.as_deref().and_then(|b| b.canonicalize().ok()) != dir.canonicalize().ok()
        && std::env::set_current_dir(dir).is_ok();
    let out = f();
    if moved && let Some(b) = before {
        let _ = std::env::set_current_dir(b);
    }
    out
}
