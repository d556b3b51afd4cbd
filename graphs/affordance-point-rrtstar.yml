# Baseline "Affordance Point + RRT*" (Table 1): affordance-point-astar.yml with RRT* as the planner.
extends: affordance-point-astar.yml
set:
  - "placement.planning.planner=rrt_star"
  - "placement.label=affordance_point+rrt_star"
  - "executor.output_dir=out/affordance-point-rrtstar"
