# The reachability ablation (issue 13): ours-reach.yml without the semantic term. w_sem = 1 in
# every round (w = R(x)^alpha_t), and each round's picks are the shown candidates of highest
# weight, not the VLM's: the VLM still gives the direction and the affordance point g (the
# sampling centre) and is still asked to rank (the graph is the same), but its ranking is not
# used. What the candidates' semantic judgement contributes is ours-reach minus this.
extends: ours-reach.yml
set:
  - "sampler.sampler.semantic=false"
  - "executor.output_dir=out/reach-only"
