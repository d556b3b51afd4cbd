# The projection ablation (the paper's section "Ablation on Affordance Guidance Projection"):
# the full method (the 12 arrows, "A" and F_t, and the projection): the ablation's reference row, on the same real VLM.
# It needs a real VLM: the simulated one reads coordinates, not the images, so the variants
# cannot change its answers. Give it an OpenAI-compatible endpoint; with none, `bench tasks`
# refuses, and a run stops at its start naming the missing key.
#
#   OPENAI_API_KEY=... target/release/dataflow run graphs/ablation-full.yml
#   target/release/dataflow bench tasks --methods 'ablation-*' [--set vlm.openai.base_url=http://127.0.0.1:8000 --set vlm.openai.preset=vllm --set vlm.openai.model=... --set vlm.openai.api_key_env=null]
extends: ../dataflow.yml
set:
  - "vlm.backend=openai"
  - "executor.output_dir=out/ablation-full"
