# The paper's method (Lin et al., AAAI 2026): the default graph, ../dataflow.yml, unchanged.
# Its nodes run in the repository root (the extended file's folder).
#
#   target/release/dataflow run graphs/ours.yml [--record out/ours.mcap]
extends: ../dataflow.yml
