# Baseline "Object Center + RRT*" (Table 1): object-center-astar.yml with RRT* as the planner.
extends: object-center-astar.yml
set:
  - "placement.planning.planner=rrt_star"
  - "placement.label=object_center+rrt_star"
  - "executor.output_dir=out/object-center-rrtstar"
