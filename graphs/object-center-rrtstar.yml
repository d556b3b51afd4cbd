# Baseline "Object Center + RRT*" (Table 1): object-center-astar.yml with RRT* as the planner
# (the same X_free at r* = 0.7 m; RRT* runs its 3000 iterations, never a time budget, so the
# same seed gives the same path on any machine).
extends: object-center-astar.yml
set:
  - "placement.planning.planner=rrt_star"
  - "placement.label=object_center+rrt_star"
  - "executor.output_dir=out/object-center-rrtstar"
