# The projection ablation (the paper's section "Ablation on Affordance Guidance Projection"):
# "No 12 Arrows": "A" and F_t kept, the 12 auxiliary arrows removed.
# It needs a real VLM: the simulated one reads coordinates, not the images, so the variants
# cannot change its answers. Give it an OpenAI-compatible endpoint; with none, `bench tasks`
# refuses, and a run stops at its start naming the missing key.
#
#   OPENAI_API_KEY=... target/release/dataflow run graphs/ablation-no-arrows.yml
#   target/release/dataflow bench tasks --methods 'ablation-*' [--set vlm.openai.base_url=http://127.0.0.1:8000 --set vlm.openai.preset=vllm --set vlm.openai.model=... --set vlm.openai.api_key_env=null]
extends: ../dataflow.yml
set:
  - "vlm.backend=openai"
  - "renderer.variant=no_arrows"
  - "executor.output_dir=out/ablation-no-arrows"
