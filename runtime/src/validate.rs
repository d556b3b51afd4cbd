//! Validation as pure functions: a composed [`GraphSpec`] becomes a resolved [`Plan`] (every
//! input bound to a producer's output, every port typed where the types are known, transports
//! chosen), or every problem found, each at its file:line:col.
//!
//! A node whose operator is unknown or whose config is bad is reported once: its ports are then
//! unknown, and its consumers' inputs are not checked against it (they would only repeat it).

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use dataflow_api::message::{kind_by_id, kind_by_name};
use dataflow_api::{ConfigError, Ports, Registry};

use crate::compose::node_ids;
use crate::plan::{DEFAULT_QUEUE, Diagnostic, NodeKind, Plan, PlanInput, PlanNode, PlanOutput, Transport};
use crate::spec::{self, GraphSpec, NodeSpec, Pos, SourceMap};

/// Parses and validates graph text.
pub fn validate_text(text: &str, base_dir: &Path, registry: &Registry) -> Result<Plan, Vec<Diagnostic>> {
    let (spec, map) = spec::parse(text).map_err(|f| {
        vec![Diagnostic { pos: f.pos.unwrap_or(Pos::START), message: format!("invalid graph: {}", f.message) }]
    })?;
    validate(&spec, &map, base_dir, registry)
}

/// Validates a composed spec. Collects every problem rather than stopping at the first.
pub fn validate(
    spec: &GraphSpec,
    map: &SourceMap,
    base_dir: &Path,
    registry: &Registry,
) -> Result<Plan, Vec<Diagnostic>> {
    let mut errs: Vec<Diagnostic> = Vec::new();
    if spec.nodes.is_empty() {
        errs.push(Diagnostic {
            pos: map.value("nodes"),
            message: "the graph has no nodes, expected at least one".into(),
        });
    }
    errs.extend(check_ids(spec, map));
    let decls: Vec<NodeDecl> = spec
        .nodes
        .iter()
        .enumerate()
        .map(|(i, node)| {
            let (decl, node_errs) = declare_node(i, node, map, registry);
            errs.extend(node_errs);
            errs.extend(check_external_config(i, node, &decl.config, map, base_dir));
            decl
        })
        .collect();
    let index = node_index(spec);
    let (mut bound, input_errs) = bind_inputs(spec, map, &decls, &index);
    errs.extend(input_errs);
    if !errs.is_empty() {
        return Err(errs);
    }
    mark_cycles(&index, &mut bound);
    Ok(assemble(spec, base_dir, decls, bound))
}

/// What pass 1 learnt about one node.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct NodeDecl {
    pub kind: Option<NodeKind>,
    pub config: serde_json::Value,
    /// Its outputs and their kind ids; `None` when they cannot be known (unknown operator, bad
    /// config): its consumers are then not checked against it.
    pub outputs: Option<Vec<(String, Option<u16>)>>,
    /// The inputs it accepts and their kind ids; `None` = any name (an external program, or a
    /// node whose ports are unknown).
    pub inputs: Option<BTreeMap<String, Option<u16>>>,
    /// The inputs it needs (not declared optional), with their kind names, in declared order.
    pub required: Vec<(String, &'static str)>,
}

pub(crate) fn valid_id(id: &str) -> Result<(), String> {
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

/// Node ids: well formed and unique.
pub(crate) fn check_ids(spec: &GraphSpec, map: &SourceMap) -> Vec<Diagnostic> {
    let mut errs = Vec::new();
    let mut seen: BTreeMap<&str, usize> = BTreeMap::new();
    for (i, node) in spec.nodes.iter().enumerate() {
        let pos = map.value(&format!("nodes[{i}].id"));
        if let Err(message) = valid_id(&node.id) {
            errs.push(Diagnostic { pos, message });
        }
        if let Some(first) = seen.insert(&node.id, i) {
            let line = map.value(&format!("nodes[{first}].id")).line;
            errs.push(Diagnostic {
                pos,
                message: format!("duplicate node id `{}`, first defined at line {line}", node.id),
            });
        }
    }
    errs
}

/// Where a config error points: the offending value, or for an unknown key the key itself.
pub(crate) fn config_pos(map: &SourceMap, node: usize, e: &ConfigError) -> Pos {
    let path = match e.path.as_str() {
        "" => format!("nodes[{node}].config"),
        p if p.starts_with('[') => format!("nodes[{node}].config{p}"),
        p => format!("nodes[{node}].config.{p}"),
    };
    if e.message.starts_with("unknown field") { map.key(&path) } else { map.value(&path) }
}

/// An external node's config against its JSON schema ([`crate::config_schema`]).
fn check_external_config(
    i: usize,
    node: &NodeSpec,
    config: &serde_json::Value,
    map: &SourceMap,
    base_dir: &Path,
) -> Vec<Diagnostic> {
    if node.config_schema.is_some() && node.operator.is_some() {
        return vec![Diagnostic {
            pos: map.value(&format!("nodes[{i}].config_schema")),
            message: format!(
                "node `{}`: `config_schema:` belongs to `path:` nodes; built-in operators check their own config",
                node.id
            ),
        }];
    }
    if node.path.is_none() {
        return Vec::new();
    }
    let Some(path) = crate::config_schema::schema_path(node, base_dir) else { return Vec::new() };
    let at_schema = if node.config_schema.is_some() { "config_schema" } else { "path" };
    match crate::config_schema::ConfigSchema::load(&path) {
        Err(message) => vec![Diagnostic {
            pos: map.value(&format!("nodes[{i}].{at_schema}")),
            message: format!("node `{}`: its config schema: {message}", node.id),
        }],
        Ok(schema) => {
            let shown = node.config_schema.clone().unwrap_or_else(|| path.display().to_string());
            schema
                .check(config)
                .into_iter()
                .map(|(at, what)| {
                    let e = ConfigError::at(at.clone(), what.clone());
                    let at = if at.is_empty() { String::new() } else { format!(" at `{at}`") };
                    Diagnostic {
                        pos: config_pos(map, i, &e),
                        message: format!("bad config for node `{}`{at}: {what} (schema {shown})", node.id),
                    }
                })
                .collect()
        }
    }
}

/// A config error as a diagnostic of node `node`.
pub(crate) fn config_diagnostic(map: &SourceMap, node: usize, operator: &str, e: &ConfigError) -> Diagnostic {
    let at = if e.path.is_empty() { String::new() } else { format!(" at `{}`", e.path) };
    Diagnostic {
        pos: config_pos(map, node, e),
        message: format!("bad config for operator `{operator}`{at}: {}", e.message),
    }
}

/// Pass 1, one node: its kind, its config as JSON, its ports (from the operator's config or the
/// external node's `outputs:`), and what is wrong with them.
pub(crate) fn declare_node(
    i: usize,
    node: &NodeSpec,
    map: &SourceMap,
    registry: &Registry,
) -> (NodeDecl, Vec<Diagnostic>) {
    let mut errs = Vec::new();
    let mut err = |pos: Pos, message: String| errs.push(Diagnostic { pos, message });
    let at = |field: &str| map.value(&format!("nodes[{i}].{field}"));
    let config = match node.config.as_ref().map(spec::yaml_to_json).transpose() {
        Ok(c) => c.unwrap_or(serde_json::Value::Null),
        Err(m) => {
            err(at("config"), m);
            serde_json::Value::Null
        }
    };
    let mut decl = NodeDecl { kind: None, config, outputs: None, inputs: None, required: Vec::new() };
    match (&node.operator, &node.path) {
        (Some(_), Some(_)) => {
            err(at("path"), format!("node `{}` has both `operator:` and `path:`, expected exactly one", node.id))
        }
        (None, None) => err(
            map.value(&format!("nodes[{i}]")),
            format!("node `{}` has neither `operator:` nor `path:`, expected exactly one", node.id),
        ),
        (Some(op), None) => {
            decl.kind = Some(NodeKind::Operator { name: op.clone() });
            match registry.get(op) {
                None => {
                    let names: Vec<_> = registry.names().collect();
                    err(at("operator"), format!("unknown operator `{op}`, expected one of: {}", names.join(", ")));
                }
                Some(desc) => match (desc.ports)(&decl.config) {
                    Err(e) => errs.push(config_diagnostic(map, i, op, &e)),
                    Ok(ports) => {
                        errs.extend(check_declared_outputs(i, node, op, &ports, map));
                        decl.outputs =
                            Some(ports.outputs.iter().map(|p| (p.name.clone(), p.kind.map(|k| k.id))).collect());
                        decl.inputs =
                            Some(ports.inputs.iter().map(|p| (p.name.clone(), p.kind.map(|k| k.id))).collect());
                        decl.required = ports
                            .inputs
                            .iter()
                            .filter(|p| !p.optional)
                            .map(|p| (p.name.clone(), p.kind.map_or("any kind", |k| k.name)))
                            .collect();
                    }
                },
            }
        }
        (None, Some(path)) => {
            let (outputs, output_errs) = external_outputs(i, node, map);
            errs.extend(output_errs);
            decl.outputs = Some(outputs);
            decl.kind = Some(NodeKind::External { path: path.clone(), args: node.args.clone() });
        }
    }
    if let Some(d) = &node.deploy
        && !crate::remote::valid_machine_name(&d.machine)
    {
        errs.push(Diagnostic {
            pos: at("deploy.machine"),
            message: format!(
                "deploy machine `{}`: expected a name of letters, digits, `-` or `_` (the name a `dataflow daemon \
                 --machine` was given, or `local`)",
                d.machine
            ),
        });
    }
    if node.operator.is_some() && !node.args.is_empty() {
        errs.push(Diagnostic {
            pos: at("args"),
            message: format!("node `{}`: `args:` belongs to `path:` nodes; built-in operators take `config:`", node.id),
        });
    }
    (decl, errs)
}

/// A built-in node's `outputs:` (optional, for documentation and kind checks) must name its
/// operator's outputs with their kinds.
fn check_declared_outputs(i: usize, node: &NodeSpec, op: &str, ports: &Ports, map: &SourceMap) -> Vec<Diagnostic> {
    let mut errs = Vec::new();
    for (j, o) in node.outputs.iter().enumerate() {
        let pos = map.value(&format!("nodes[{i}].outputs[{j}]"));
        match ports.outputs.iter().find(|p| p.name == o.name) {
            None => {
                let names: Vec<&str> = ports.outputs.iter().map(|p| p.name.as_str()).collect();
                errs.push(Diagnostic {
                    pos,
                    message: format!(
                        "operator `{op}` has no output `{}`, expected one of: {}",
                        o.name,
                        names.join(", ")
                    ),
                })
            }
            Some(p) => {
                if let (Some(k), Some(pk)) = (&o.kind, p.kind)
                    && k != pk.name
                {
                    errs.push(Diagnostic {
                        pos,
                        message: format!("output `{}` of operator `{op}` carries {}, not {k}", o.name, pk.name),
                    });
                }
            }
        }
    }
    errs
}

/// An external node's outputs, as its `outputs:` declares them.
fn external_outputs(i: usize, node: &NodeSpec, map: &SourceMap) -> (Vec<(String, Option<u16>)>, Vec<Diagnostic>) {
    let mut errs = Vec::new();
    let mut outputs = Vec::new();
    for (j, o) in node.outputs.iter().enumerate() {
        let pos = map.value(&format!("nodes[{i}].outputs[{j}]"));
        let kind = match &o.kind {
            None => None,
            Some(name) => match kind_by_name(name) {
                Some(k) => Some(k.id),
                None => {
                    let names: Vec<&str> = dataflow_api::message::kinds().iter().map(|k| k.name).collect();
                    errs.push(Diagnostic {
                        pos,
                        message: format!("unknown message kind `{name}`, expected one of: {}", names.join(", ")),
                    });
                    None
                }
            },
        };
        if let Err(m) = valid_id(&o.name) {
            errs.push(Diagnostic { pos, message: format!("output name: {m}") });
        }
        outputs.push((o.name.clone(), kind));
    }
    (outputs, errs)
}

/// Node id -> its index in the graph (a duplicated id, an error of its own, maps to its last node).
fn node_index(spec: &GraphSpec) -> BTreeMap<&str, usize> {
    spec.nodes.iter().enumerate().map(|(i, n)| (n.id.as_str(), i)).collect()
}

/// Pass 2: binds every node's inputs to producers' outputs, checking names and kinds.
pub(crate) fn bind_inputs(
    spec: &GraphSpec,
    map: &SourceMap,
    decls: &[NodeDecl],
    index: &BTreeMap<&str, usize>,
) -> (Vec<Vec<PlanInput>>, Vec<Diagnostic>) {
    let mut errs = Vec::new();
    let mut err = |pos: Pos, message: String| errs.push(Diagnostic { pos, message });
    let mut bound: Vec<Vec<PlanInput>> = vec![Vec::new(); spec.nodes.len()];
    for (i, node) in spec.nodes.iter().enumerate() {
        // A required input left unbound: the node would wait on it for ever. (Not reported
        // beside an input name it does not have: most likely the same slip, named there.)
        let misnamed = decls[i].inputs.as_ref().is_some_and(|a| node.inputs.keys().any(|n| !a.contains_key(n)));
        let unbound = decls[i].required.iter().filter(|(name, _)| !misnamed && !node.inputs.contains_key(name));
        for (name, kind) in unbound {
            let pos = if node.inputs.is_empty() {
                map.value(&format!("nodes[{i}]"))
            } else {
                map.key(&format!("nodes[{i}].inputs"))
            };
            err(
                pos,
                format!(
                    "node `{}` leaves its required input `{name}` ({kind}) unbound: operator `{}` needs it to run; \
                     bind it (`inputs: {{{name}: <node>/<output>}}`)",
                    node.id,
                    node.operator.as_deref().unwrap_or("?"),
                ),
            );
        }
        for (name, input) in &node.inputs {
            let vpos = map.value(&format!("nodes[{i}].inputs.{name}"));
            let kpos = map.key(&format!("nodes[{i}].inputs.{name}"));
            let expected_kind = match &decls[i].inputs {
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
            let Some(&pi) = index.get(producer) else {
                err(
                    vpos,
                    format!(
                        "input `{name}` names node `{producer}`, which does not exist; expected one of: {}",
                        node_ids(spec)
                    ),
                );
                continue;
            };
            // The producer's ports are unknown: its own error says why.
            let Some(outputs) = &decls[pi].outputs else { continue };
            let Some((_, declared_kind)) = outputs.iter().find(|(o, _)| o == output) else {
                let mut outs: Vec<&str> = outputs.iter().map(|(o, _)| o.as_str()).collect();
                outs.sort();
                err(
                    vpos,
                    format!(
                        "input `{name}` names `{producer}/{output}`, but node `{producer}` has no output `{output}`; expected one of: {}",
                        if outs.is_empty() { "(it declares no outputs)".to_string() } else { outs.join(", ") }
                    ),
                );
                continue;
            };
            if let (Some(want), Some(have)) = (expected_kind, *declared_kind)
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
            // Only shared memory on one machine; between machines, Zenoh.
            let across_machines = machine_of(&spec.nodes[pi]) != machine_of(node);
            bound[i].push(PlanInput {
                name: name.clone(),
                producer: producer.to_string(),
                output: output.to_string(),
                kind: expected_kind.or(*declared_kind),
                queue_size: input.queue_size.unwrap_or(DEFAULT_QUEUE),
                drop: input.drop,
                transport: if either_external || across_machines { Transport::Zenoh } else { Transport::Iceoryx2 },
                in_cycle: false,
            });
        }
    }
    (bound, errs)
}

/// A producer is "in the cycle" of a consumer when both are in one strongly connected
/// component (the sampler <-> VLM loop): the loop's driver then decides when the loop ends.
pub(crate) fn mark_cycles(index: &BTreeMap<&str, usize>, bound: &mut [Vec<PlanInput>]) {
    let edges: Vec<Vec<usize>> = (0..bound.len())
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
}

/// The machine a node is deployed on (`local` without `deploy:`).
fn machine_of(node: &crate::spec::NodeSpec) -> &str {
    node.deploy.as_ref().map_or("local", |d| d.machine.as_str())
}

/// The plan of a graph that validated.
fn assemble(spec: &GraphSpec, base_dir: &Path, decls: Vec<NodeDecl>, bound: Vec<Vec<PlanInput>>) -> Plan {
    let nodes = spec
        .nodes
        .iter()
        .zip(decls)
        .enumerate()
        .map(|(i, (node, decl))| {
            let kind = decl.kind.expect("a node that validated has a kind");
            let is_external = matches!(kind, NodeKind::External { .. });
            let names: BTreeSet<&(String, Option<u16>)> = decl.outputs.iter().flatten().collect();
            let outputs: Vec<PlanOutput> = names
                .into_iter()
                .map(|(o, kind)| {
                    let consumers: Vec<&PlanInput> =
                        bound.iter().flatten().filter(|inp| inp.producer == node.id && inp.output == *o).collect();
                    PlanOutput {
                        name: o.clone(),
                        kind: kind.or_else(|| consumers.iter().find_map(|c| c.kind)),
                        iceoryx2: !is_external,
                        zenoh: is_external || consumers.iter().any(|c| c.transport == Transport::Zenoh),
                        consumers: consumers.len(),
                        max_queue: consumers.iter().map(|c| c.queue_size).max().unwrap_or(DEFAULT_QUEUE),
                    }
                })
                .collect();
            PlanNode {
                id: node.id.clone(),
                kind,
                config: decl.config,
                inputs: bound[i].clone(),
                outputs,
                env: node.env.clone(),
                build: node.build.clone().map(|b| b.0).unwrap_or_default(),
                machine: machine_of(node).to_string(),
            }
        })
        .collect();
    Plan {
        namespace: spec.namespace.clone().unwrap_or_else(|| "dataflow".into()),
        base_dir: base_dir.to_path_buf(),
        nodes,
        zenoh_listen: spec.zenoh.listen.clone(),
        zenoh_connect: spec.zenoh.connect.clone(),
    }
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

#[cfg(test)]
mod tests {
    use dataflow_api::messages::test::Counter;
    use dataflow_api::{BuiltinOperator, Context, Flow, Operator, OperatorError, Output, Received, Validate};
    use serde::Deserialize;

    use super::*;

    /// A source with a config rule (`count` <= 100) and a construction-only failure
    /// (`file` must exist), like the real operators' configs.
    struct Source;

    #[derive(Debug, Default, Deserialize)]
    #[serde(deny_unknown_fields, default)]
    struct SourceConfig {
        count: u32,
        file: Option<String>,
    }

    impl Validate for SourceConfig {
        fn validate(&self) -> Result<(), ConfigError> {
            if self.count > 100 {
                return Err(ConfigError::at("count", format!("at most 100, got {}", self.count)));
            }
            Ok(())
        }
    }

    const VALUE: Output<Counter> = Output::new("value");

    impl Operator for Source {
        fn on_input(&mut self, _: Received<'_>, _: &mut Context<'_>) -> Result<Flow, OperatorError> {
            Ok(Flow::Continue)
        }
    }

    impl BuiltinOperator for Source {
        const NAME: &'static str = "source";
        const SUMMARY: &'static str = "counts";
        type Config = SourceConfig;
        fn ports(_: &SourceConfig) -> Ports {
            Ports::new().output(&VALUE)
        }
        fn new(config: SourceConfig) -> Result<Self, ConfigError> {
            match config.file {
                Some(f) if !Path::new(&f).exists() => Err(ConfigError::at("file", format!("no such file {f}"))),
                _ => Ok(Source),
            }
        }
    }

    /// A sink of Counter messages.
    struct Sink;

    #[derive(Debug, Default, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct NoConfig {}

    impl Validate for NoConfig {}

    impl Operator for Sink {
        fn on_input(&mut self, _: Received<'_>, _: &mut Context<'_>) -> Result<Flow, OperatorError> {
            Ok(Flow::Continue)
        }
    }

    impl BuiltinOperator for Sink {
        const NAME: &'static str = "sink";
        const SUMMARY: &'static str = "takes counters";
        type Config = NoConfig;
        fn ports(_: &NoConfig) -> Ports {
            Ports::new().input::<Counter>("in")
        }
        fn new(_: NoConfig) -> Result<Self, ConfigError> {
            Ok(Sink)
        }
    }

    fn registry() -> Registry {
        let mut r = Registry::new();
        r.add::<Source>();
        r.add::<Sink>();
        r
    }

    /// Validates `text`; the diagnostics as `line:col message` strings, then those of
    /// construction (what `dataflow check` adds after validation).
    fn check(text: &str) -> Vec<String> {
        let (spec, map) = spec::parse(text).unwrap();
        let show = |d: &Diagnostic| format!("{}:{} {}", d.pos.line, d.pos.col, d.message);
        match validate(&spec, &map, Path::new("."), &registry()) {
            Err(errs) => errs.iter().map(show).collect(),
            Ok(plan) => crate::plan::construct_builtins(&plan, &map, &registry()).iter().map(show).collect(),
        }
    }

    const SINK: &str = "  - id: b\n    operator: sink\n    inputs: {in: a/value}\n";

    #[test]
    fn each_problem_is_reported_once_at_its_place() {
        let cases: &[(&str, &[&str])] = &[
            // Good.
            ("nodes:\n  - id: a\n    operator: source\n", &[]),
            // A config rule, at the offending value; the consumer is not blamed too.
            (
                "nodes:\n  - id: a\n    operator: source\n    config: {count: 101}\n",
                &["4:21 bad config for operator `source` at `count`: at most 100, got 101"],
            ),
            // A type error and an unknown key, at the value and at the key.
            (
                "nodes:\n  - id: a\n    operator: source\n    config:\n      count: many\n",
                &["5:14 bad config for operator `source` at `count`: invalid type: string \"many\", expected u32"],
            ),
            (
                "nodes:\n  - id: a\n    operator: source\n    config:\n      colour: red\n",
                &[
                    "5:7 bad config for operator `source` at `colour`: unknown field `colour`, expected `count` or `file`",
                ],
            ),
            // What only construction finds, found by check too.
            (
                "nodes:\n  - id: a\n    operator: source\n    config: {file: /no/such/file}\n",
                &["4:20 bad config for operator `source` at `file`: no such file /no/such/file"],
            ),
            // An unknown operator: one error, not one more per consumer.
            (
                "nodes:\n  - id: a\n    operator: sauce\n",
                &["3:15 unknown operator `sauce`, expected one of: sink, source"],
            ),
            // Ids.
            (
                "nodes:\n  - id: a/b\n    operator: source\n",
                &[
                    "2:9 id `a/b` contains `/`, which separates node and output in inputs; expected letters, digits, `_` or `-`",
                ],
            ),
            (
                "nodes:\n  - id: a\n    operator: source\n  - id: a\n    operator: source\n",
                &["4:9 duplicate node id `a`, first defined at line 2"],
            ),
            // Inputs.
            (
                "nodes:\n  - id: a\n    operator: source\n  - id: b\n    operator: sink\n    inputs: {in: a/nothing}\n",
                &["6:18 input `in` names `a/nothing`, but node `a` has no output `nothing`; expected one of: value"],
            ),
            (
                "nodes:\n  - id: a\n    operator: source\n  - id: b\n    operator: sink\n    inputs: {in: z/value}\n",
                &["6:18 input `in` names node `z`, which does not exist; expected one of: a, b"],
            ),
            (
                "nodes:\n  - id: a\n    operator: source\n  - id: b\n    operator: sink\n    inputs: {out: a/value}\n",
                &["6:14 operator `sink` has no input `out`, expected one of: in"],
            ),
            (
                "nodes:\n  - id: a\n    operator: source\n  - id: b\n    operator: sink\n    inputs: {in: {source: a/value, queue_size: 0}}\n",
                &["6:18 input `in`: queue_size 0, expected at least 1"],
            ),
            (
                "nodes:\n  - id: a\n    path: cam\n    outputs: [value: DepthImage]\n  - id: b\n    operator: sink\n    inputs: {in: a/value}\n",
                &["7:18 port type mismatch: input `b.in` expects Counter, but `a/value` carries DepthImage"],
            ),
            // Node shape.
            (
                "nodes:\n  - id: a\n    operator: source\n    path: x\n",
                &["4:11 node `a` has both `operator:` and `path:`, expected exactly one"],
            ),
            (
                "nodes:\n  - id: a\n    operator: source\n    args: [x]\n",
                &["4:11 node `a`: `args:` belongs to `path:` nodes; built-in operators take `config:`"],
            ),
            (
                "nodes:\n  - id: a\n    operator: source\n    deploy: {machine: robot/arm}\n",
                &[
                    "4:23 deploy machine `robot/arm`: expected a name of letters, digits, `-` or `_` (the name a `dataflow daemon --machine` was given, or `local`)",
                ],
            ),
            ("nodes: []\n", &["1:8 the graph has no nodes, expected at least one"]),
        ];
        for (text, expected) in cases {
            // A node with a bad config or an unknown operator gets a consumer, which must not be
            // blamed for it.
            let blames_node_a =
                ["count: 101", "count: many", "colour", "file:", "sauce"].iter().any(|k| text.contains(k));
            let text = if blames_node_a { format!("{text}{SINK}") } else { text.to_string() };
            assert_eq!(check(&text), *expected, "{text}");
        }
    }

    #[test]
    fn edges_get_transports_and_cycles() {
        let text = "nodes:\n  - id: a\n    operator: source\n  - id: b\n    operator: sink\n    inputs: {in: a/value}\n  - id: c\n    path: x\n    inputs: {in: a/value}\n";
        let (spec, map) = spec::parse(text).unwrap();
        let plan = validate(&spec, &map, Path::new("."), &registry()).unwrap();
        let a = plan.node("a").unwrap();
        assert_eq!((a.outputs[0].iceoryx2, a.outputs[0].zenoh, a.outputs[0].consumers), (true, true, 2));
        assert_eq!(plan.node("b").unwrap().inputs[0].transport, Transport::Iceoryx2);
        assert_eq!(plan.node("c").unwrap().inputs[0].transport, Transport::Zenoh);
        assert!(!plan.node("b").unwrap().inputs[0].in_cycle);
        // A two-node loop: each is in the other's cycle.
        let edges = vec![vec![1], vec![0], vec![]];
        let scc = strongly_connected(&edges);
        assert_eq!(scc[0], scc[1]);
        assert_ne!(scc[0], scc[2]);
    }

    #[test]
    fn edges_between_machines_go_over_zenoh_and_within_one_stay_in_shared_memory() {
        let text = "nodes:\n  - id: a\n    operator: source\n    deploy: {machine: robot}\n  - id: b\n    operator: sink\n    deploy: {machine: robot}\n    inputs: {in: a/value}\n  - id: c\n    operator: sink\n    inputs: {in: a/value}\n";
        let (spec, map) = spec::parse(text).unwrap();
        let plan = validate(&spec, &map, Path::new("."), &registry()).unwrap();
        assert_eq!(plan.node("a").unwrap().machine, "robot");
        assert_eq!(plan.node("c").unwrap().machine, "local");
        assert_eq!(plan.node("b").unwrap().inputs[0].transport, Transport::Iceoryx2);
        assert_eq!(plan.node("c").unwrap().inputs[0].transport, Transport::Zenoh);
        let a = plan.node("a").unwrap();
        assert_eq!((a.outputs[0].iceoryx2, a.outputs[0].zenoh), (true, true));
        // A recording coordinator on `local` also reads `robot`'s outputs over Zenoh; one on
        // `robot` reads `local`'s.
        let text = "nodes:\n  - id: a\n    operator: source\n    deploy: {machine: robot}\n  - id: b\n    operator: sink\n    deploy: {machine: robot}\n    inputs: {in: a/value}\n";
        let (spec, map) = spec::parse(text).unwrap();
        let b_only = validate(&spec, &map, Path::new("."), &registry()).unwrap();
        assert!(!b_only.node("a").unwrap().outputs[0].zenoh);
        let coordinated = crate::supervisor::for_coordinator(&b_only, "local", true);
        assert!(coordinated.node("a").unwrap().outputs[0].zenoh);
        assert!(!crate::supervisor::for_coordinator(&b_only, "local", false).node("a").unwrap().outputs[0].zenoh);
        assert!(!crate::supervisor::for_coordinator(&b_only, "robot", true).node("a").unwrap().outputs[0].zenoh);
    }
}
