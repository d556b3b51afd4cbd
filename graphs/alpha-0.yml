# Table 2 of the paper: the method with a fixed weighting coefficient alpha = 0 instead of the
# increasing schedule alpha_t (everything else as ../dataflow.yml).
extends: ../dataflow.yml
set:
  - "sampler.sampler.alpha={fixed: 0}"
