//! Navigation planning on the global map inflated by the robot radius:
//! * coarse navigation (the paper's navigation stage): A* to a waypoint within 1.5 m of p_t,
//!   facing the object;
//! * the fixed-distance baselines (Object Center / Affordance Point + A* / RRT*): the planner
//!   reaches the nearest collision-free pose at r* = 0.7 m from the target point (the object
//!   centre c_t or the affordance point g), restricted to X_free, facing the target with the
//!   arm (as the sampler's placements).

use dataflow_api::messages::planning::{PathPlanner, PlannedPath};
use dataflow_api::messages::sensor::{OccupancyGrid, Pose2};
use dataflow_api::operator::{ConfigError, Validate};
use serde::{Deserialize, Serialize};

use crate::astar::{Goal, GoalShape, astar};
use crate::error::{PlannerError, finite};
use crate::grid::{FreeSpace, InflationConfig, NavGrid};
use crate::rrt_star::{RrtStarConfig, rrt_star};
use crate::sampler::facing_with_arm;

/// How the map is read and which planner runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerSettings {
    /// Inflation radius: TIAGo++'s base footprint radius (0.27 m) plus a margin. Default 0.3.
    pub robot_radius: f64,
    /// Whether unknown cells (255) are traversable. Default false.
    pub unknown_is_free: bool,
    /// Default A*.
    pub planner: PathPlanner,
    /// RRT* parameters (used when `planner: rrt_star`).
    pub rrt_star: RrtStarConfig,
}

impl Default for PlannerSettings {
    fn default() -> Self {
        PlannerSettings {
            robot_radius: 0.3,
            unknown_is_free: false,
            planner: PathPlanner::Astar,
            rrt_star: RrtStarConfig::default(),
        }
    }
}

/// The inflation radius's range and RRT*'s parameters (`rrt_star.*`, whichever planner runs), so
/// that `dataflow check` refuses them rather than every plan failing at run time.
/// [`NavGrid::inflate`] still checks its radius: it takes any [`InflationConfig`].
impl Validate for PlannerSettings {
    fn validate(&self) -> Result<(), ConfigError> {
        if !(self.robot_radius.is_finite() && self.robot_radius >= 0.0) {
            return Err(ConfigError::at("robot_radius", format!("must be finite and >= 0, got {}", self.robot_radius)));
        }
        self.rrt_star.validate().map_err(|e| e.within("rrt_star"))
    }
}

impl PlannerSettings {
    pub fn inflate(&self, map: &OccupancyGrid) -> Result<NavGrid, PlannerError> {
        NavGrid::inflate(
            map,
            InflationConfig { robot_radius: self.robot_radius, unknown_is_free: self.unknown_is_free },
        )
    }
}

/// Plans from `start` to `goal` with the configured planner; the goal pose faces `face` with an
/// arm mounted `arm_lateral_offset_m` left of the base axis (0: with the base centre, the camera).
pub fn plan(
    nav: &NavGrid,
    start: &Pose2,
    goal: &Goal,
    face: [f64; 2],
    arm_lateral_offset_m: f64,
    settings: &PlannerSettings,
    seed: u64,
) -> Result<PlannedPath, PlannerError> {
    finite("start pose", &[start.x, start.y, start.yaw])?;
    finite("target point", &face)?;
    let s = [start.x, start.y];
    let (waypoints, effort) = match settings.planner {
        PathPlanner::Astar => {
            let cell = nav
                .frame
                .cell_of(start.x, start.y)
                .ok_or(PlannerError::StartNotFree { start: s, why: "outside the map" })?;
            let path = astar(nav, cell, goal)?;
            let mut waypoints = vec![s];
            waypoints.extend(path.cells.iter().skip(1).map(|&c| nav.frame.cell_center(c)));
            (waypoints, path.expanded)
        }
        PathPlanner::RrtStar => {
            let path = rrt_star(nav, s, goal, &settings.rrt_star, seed)?;
            (path.waypoints, path.iterations)
        }
    };
    let end = *waypoints.last().unwrap_or(&s);
    let goal_pose = facing_with_arm(end, face, arm_lateral_offset_m)?;
    let length_m = waypoints.windows(2).map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1])).sum();
    Ok(PlannedPath { goal: goal_pose, waypoints, length_m, effort })
}

/// Coarse navigation: to the nearest traversable waypoint at a distance in `[min, reach]`
/// (the paper: within 1.5 m) of p_t, facing it.
pub fn coarse_navigation(
    map: &OccupancyGrid,
    start: &Pose2,
    p_t: [f64; 2],
    [min, reach]: [f64; 2],
    settings: &PlannerSettings,
    seed: u64,
) -> Result<PlannedPath, PlannerError> {
    finite("object position p_t", &p_t)?;
    let nav = settings.inflate(map)?;
    let goal = Goal::new(&nav, GoalShape::Annulus { centre: p_t, r_in: min, r_out: reach }, None)?;
    plan(&nav, start, &goal, p_t, 0.0, settings, seed)
}

/// The fixed-distance baselines: the nearest reachable pose at `r_star +- tolerance` from the
/// target (in X_free when given), facing the target.
#[allow(clippy::too_many_arguments)] // each argument is one of the baseline's stated inputs
pub fn fixed_distance_placement(
    map: &OccupancyGrid,
    x_free: Option<&OccupancyGrid>,
    start: &Pose2,
    target: [f64; 2],
    r_star: f64,
    tolerance: f64,
    arm_lateral_offset_m: f64,
    settings: &PlannerSettings,
    seed: u64,
) -> Result<PlannedPath, PlannerError> {
    finite("target point", &target)?;
    let nav = settings.inflate(map)?;
    let free = x_free.map(FreeSpace::from_grid).transpose()?;
    let shape = GoalShape::Annulus { centre: target, r_in: (r_star - tolerance).max(0.0), r_out: r_star + tolerance };
    let goal = Goal::new(&nav, shape, free.as_ref())?;
    plan(&nav, start, &goal, target, arm_lateral_offset_m, settings, seed)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::grid_from;

    /// A 6 m x 6 m room (walls on the border) with a 1 m x 0.6 m object at (3, 4).
    fn room() -> OccupancyGrid {
        grid_from(120, 120, 0.05, [0.0, 0.0], |x, y| {
            let wall = !(0.1..5.9).contains(&x) || !(0.1..5.9).contains(&y);
            let object = (x - 3.0).abs() < 0.5 && (y - 4.0).abs() < 0.3;
            !(wall || object)
        })
    }

    #[test]
    fn coarse_navigation_reaches_within_reach_facing_the_object() {
        let start = Pose2 { x: 1.0, y: 1.0, yaw: 0.0 };
        for planner in [PathPlanner::Astar, PathPlanner::RrtStar] {
            let settings = PlannerSettings { planner, ..PlannerSettings::default() };
            let path = coarse_navigation(&room(), &start, [3.0, 4.0], [0.0, 1.5], &settings, 3).unwrap();
            let g = path.goal;
            assert!((g.x - 3.0).hypot(g.y - 4.0) <= 1.5 + 1e-9, "{planner:?}: {g:?}");
            assert!((g.yaw - (4.0 - g.y).atan2(3.0 - g.x)).abs() < 1e-12, "faces the object");
            assert_eq!(path.waypoints[0], [1.0, 1.0]);
            let nav = settings.inflate(&room()).unwrap();
            assert!(
                path.waypoints.windows(2).all(|w| nav.segment_is_free(w[0], w[1])),
                "{planner:?}: path is collision-free"
            );
            // A* is optimal to the reach disk: about |start - p_t| - 1.5 here.
            if planner == PathPlanner::Astar {
                let lower = (2.0f64.hypot(3.0)) - 1.5;
                assert!(path.length_m >= lower - 0.05 && path.length_m < lower * 1.1, "{} vs {lower}", path.length_m);
            }
        }
    }

    /// A robot that ended beside the object (0.85 m from p_t) backs off to the viewing distance
    /// when one is set, and only turns when none is.
    #[test]
    fn coarse_navigation_keeps_a_minimum_distance_when_asked() {
        let start = Pose2 { x: 3.0, y: 3.15, yaw: 0.0 };
        let settings = PlannerSettings::default();
        let stay = coarse_navigation(&room(), &start, [3.0, 4.0], [0.0, 1.5], &settings, 0).unwrap();
        assert!(stay.length_m < 0.06, "already within reach: {stay:?}");
        let back = coarse_navigation(&room(), &start, [3.0, 4.0], [1.2, 1.5], &settings, 0).unwrap();
        let d = (back.goal.x - 3.0).hypot(back.goal.y - 4.0);
        assert!((1.2 - 0.04..=1.5 + 0.04).contains(&d), "distance {d}: {back:?}");
        assert!(back.length_m < 0.5, "the nearest such waypoint: {back:?}");
    }

    #[test]
    fn fixed_distance_placements_sit_at_r_star_in_x_free() {
        let start = Pose2 { x: 1.0, y: 1.0, yaw: 0.0 };
        // X_free: only the half-plane y > 4 (behind the object) is allowed.
        let x_free = grid_from(120, 120, 0.05, [0.0, 0.0], |_, y| y > 4.0);
        for planner in [PathPlanner::Astar, PathPlanner::RrtStar] {
            let settings = PlannerSettings { planner, ..PlannerSettings::default() };
            let path =
                fixed_distance_placement(&room(), Some(&x_free), &start, [3.0, 4.3], 0.7, 0.05, 0.0, &settings, 1)
                    .unwrap();
            let d = (path.goal.x - 3.0).hypot(path.goal.y - 4.3);
            assert!((d - 0.7).abs() <= 0.05 + 0.04, "{planner:?}: distance {d}");
            assert!(path.goal.y > 4.0, "{planner:?}: restricted to X_free: {:?}", path.goal);
        }
    }

    #[test]
    fn navigation_failures_are_typed() {
        let settings = PlannerSettings::default();
        let start = Pose2 { x: 1.0, y: 1.0, yaw: 0.0 };
        // The object enclosed by a ring wall: the goal disk exists but cannot be reached.
        let closed = grid_from(120, 120, 0.05, [0.0, 0.0], |x, y| ((x - 3.0).hypot(y - 4.0) - 1.2).abs() > 0.1);
        assert!(matches!(
            coarse_navigation(&closed, &start, [3.0, 4.0], [0.0, 1.0], &settings, 0),
            Err(PlannerError::GoalUnreachable { .. })
        ));
        // Everything near p_t is blocked.
        let solid = grid_from(120, 120, 0.05, [0.0, 0.0], |x, y| (x - 3.0).hypot(y - 4.0) > 2.0);
        assert!(matches!(
            coarse_navigation(&solid, &start, [3.0, 4.0], [0.0, 1.5], &settings, 0),
            Err(PlannerError::NoGoalCell(_))
        ));
        // Start in a wall, outside the map, NaN.
        assert!(matches!(
            coarse_navigation(&room(), &Pose2 { x: 0.05, y: 1.0, yaw: 0.0 }, [3.0, 4.0], [0.0, 1.5], &settings, 0),
            Err(PlannerError::StartNotFree { .. })
        ));
        assert!(matches!(
            coarse_navigation(&room(), &Pose2 { x: -9.0, y: 1.0, yaw: 0.0 }, [3.0, 4.0], [0.0, 1.5], &settings, 0),
            Err(PlannerError::StartNotFree { .. })
        ));
        assert!(matches!(
            coarse_navigation(&room(), &start, [f64::NAN, 4.0], [0.0, 1.5], &settings, 0),
            Err(PlannerError::NonFinite { .. })
        ));
        let rrt = PlannerSettings { planner: PathPlanner::RrtStar, ..PlannerSettings::default() };
        assert!(matches!(
            coarse_navigation(&closed, &start, [3.0, 4.0], [0.0, 1.0], &rrt, 0),
            Err(PlannerError::NoPathWithinIterations { iterations: 3000, .. })
        ));
        // X_free that excludes the whole ring.
        let none = grid_from(120, 120, 0.05, [0.0, 0.0], |_, _| false);
        assert!(matches!(
            fixed_distance_placement(&room(), Some(&none), &start, [3.0, 4.0], 0.7, 0.05, 0.0, &settings, 0),
            Err(PlannerError::NoGoalCell(_))
        ));
    }
}
