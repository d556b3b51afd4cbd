# The reachability ablation (issue 13): ours-reach.yml with a fixed alpha = 1 instead of the
# increasing alpha_t, as the paper's Table 2 does for its method (alpha-1.yml).
extends: ours-reach.yml
set:
  - "sampler.sampler.alpha={fixed: 1}"
  - "executor.output_dir=out/ours-reach-alpha-1"
