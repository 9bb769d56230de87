//! Planning on the global map: wraps `terrain::planner::{PreparedGrid, Planner}`.
//!
//! Speed: the global map is 1200 x 1200 cells (60 x 60 m at 0.05 m), and scoring, inflating and
//! searching all of it at the map rate (5 Hz) would take most of the budget. We plan over a
//! window instead: the bounding box of the known cells, the start and the goal, plus a margin
//! (`map.planning_margin_m`). Outside the known box every cell is unknown, and unknown cells all
//! score the same optimistic `unknown_score`, so a path through the margin is as good as one
//! through any farther unknown ground: the window loses no path that the margin can route around
//! a known obstacle. We keep the full resolution (rather than a coarser planning grid) because
//! the footprint inflation and the narrow gaps between obstacles are a few cells wide.
//!
//! Once the whole 60 x 60 m is known the window is the whole map, and preparing and searching it
//! anew at every map took about 90 ms. So each robot keeps its prepared window and updates it
//! over the cells the map rewrote ([`GlobalMap::rewritten_since`]), and A* keeps the cost from
//! every cell to the goal between plans ([`GoalMemory`]): the second plan to a goal builds it
//! (one whole-window backward search), and later ones repair it where the map changed and expand
//! little more than the path's cells. `benches/replan.rs` has the figures.
//!
//! Two tiers: a plan is first sought on the map's preferred scores (`GlobalMap::preferred`:
//! unprobed ground that nearby probes found collapsing is impassable there), and only when none
//! exists on the planning scores themselves; and when none exists there either, on the planning
//! scores with the narrow footprint (`PlannerConfig::narrow_inflation_radius_m`: a way the body
//! fits through lengthwise; the robot's local planner decides how it goes there). Each tier keeps
//! its own prepared window and memory.
//!
//! A robot's planner also keeps its [`Impasse`]s: discs where that robot could not get on along
//! its path although the map shows a way (its body did not fit where perception smeared an
//! obstacle, say). Every tier takes them as impassable for that robot, until its goal changes.

use terrain::grid_map::{Index, Position};
use terrain::planner::{
    Algorithm, Blocked, CellClass, GoalMemory, PlanError, Planner, PlannerConfig, PreparedGrid,
    TraversabilityGrid, cell_centre,
};

use crate::global_map::{CellRect, GlobalMap};

/// A plan in world coordinates.
#[derive(Clone, Debug, PartialEq)]
pub struct PlannedPath {
    /// Waypoints from the robot to the goal, with the interior points of straight runs dropped.
    pub waypoints: Vec<[f64; 2]>,
    pub cost: f64,
    pub length_m: f64,
    /// Every global cell on the path (row-major offsets), for "did the map change under it".
    pub cells: Vec<usize>,
    /// The path crosses ground that nearby probes found collapsing: no way around it exists
    /// (the second tier's plan).
    pub through_likely_collapse: bool,
    /// The path passes where only the narrow footprint fits (the third tier's plan).
    pub narrow: bool,
    /// The cells the search expanded and the window it searched.
    pub expanded: usize,
    pub window: CellRect,
}

/// A disc of ground one robot could not pass: its planner takes every cell whose centre lies
/// inside as impassable (T = 0).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Impasse {
    pub centre: [f64; 2],
    pub radius_m: f64,
}

impl Impasse {
    fn contains(&self, p: Position) -> bool {
        (p.x - self.centre[0]).hypot(p.y - self.centre[1]) <= self.radius_m
    }
}

/// One robot's planner: the search's scratch buffers, the prepared window and what the
/// searches learned about the cost to the goal, kept between plans.
///
/// While the window and the planner settings stay the same, a replan updates the prepared grid
/// over the cells the map rewrote since the last plan ([`PreparedGrid::update`]) instead of
/// preparing the whole window anew, and A* reuses what earlier plans to the same goal learned
/// ([`Planner::plan_remembering`]); both give exactly the plan a fresh start would.
#[derive(Default)]
pub struct RobotPlanner {
    planner: Planner,
    window_values: Vec<f32>,
    /// On the preferred scores.
    preferred: Tier,
    /// On the planning scores, when the preferred ones have no path.
    fallback: Tier,
    /// On the planning scores with the narrow footprint, when the conservative one has none.
    narrow: Tier,
    /// Where this robot could not pass.
    impasses: Vec<Impasse>,
}

/// What one tier keeps between plans.
#[derive(Default)]
struct Tier {
    prepared: Option<Prepared>,
    memory: GoalMemory,
}

/// A window prepared for planning, and the map it was read from.
struct Prepared {
    grid: PreparedGrid,
    window: CellRect,
    config: PlannerConfig,
    generation: u64,
    seq: u64,
    /// The impasses closed in it (a change prepares the window anew).
    impasses: Vec<Impasse>,
}

impl RobotPlanner {
    /// How often the costs to the goal were built, and how many costs map changes lowered since
    /// (see `GoalMemory::stats`): for logs and tests.
    pub fn memory_stats(&self) -> (u64, u64) {
        let (a, b) = self.preferred.memory.stats();
        let (c, d) = self.fallback.memory.stats();
        let (e, f) = self.narrow.memory.stats();
        (a + c + e, b + d + f)
    }

    /// Where this robot could not pass (see [`Impasse`]).
    pub fn impasses(&self) -> &[Impasse] {
        &self.impasses
    }

    /// Takes `impasse` as impassable from the next plan on.
    pub fn close(&mut self, impasse: Impasse) {
        self.impasses.push(impasse);
    }

    /// Forgets every impasse (a new goal: the operator may know better); whether there were any.
    pub fn reopen(&mut self) -> bool {
        if self.impasses.is_empty() {
            return false;
        }
        self.impasses.clear();
        true
    }

    /// Plans from `start` to `goal` on `map`. The error is a reason for people, in world terms.
    ///
    /// A goal the footprint cannot take (a spot just before a wall, closer to it than the
    /// planner's disc) is reached at the nearest cell the footprint can take within
    /// `goal_tolerance_m` less a cell of the goal, if there is one: the robot counts the goal
    /// reached within its tolerance.
    pub fn plan(
        &mut self,
        map: &GlobalMap,
        config: &PlannerConfig,
        margin_m: f64,
        start: Position,
        goal: Position,
        goal_tolerance_m: f64,
    ) -> Result<PlannedPath, String> {
        let g = *map.geometry();
        let start_cell = map.index_of(start).ok_or_else(|| {
            format!(
                "the robot at ({:.2}, {:.2}) m is outside the global map",
                start.x, start.y
            )
        })?;
        let goal_cell = map.index_of(goal).ok_or_else(|| {
            format!(
                "the goal ({:.2}, {:.2}) m is outside the global map",
                goal.x, goal.y
            )
        })?;
        let margin = (margin_m / g.resolution_m).ceil() as usize;
        let window = map
            .known_rect()
            .union(CellRect::cell(start_cell))
            .union(CellRect::cell(goal_cell))
            .grown(margin, g.width, g.height);
        let (x0, y0) = (window.x0, window.y0);
        let local = |c: Index| Index::new(c.x - x0, c.y - y0);
        let (from, to) = (local(start_cell), local(goal_cell));
        let Self {
            planner,
            window_values,
            preferred,
            fallback,
            narrow: narrow_tier,
            impasses,
        } = self;
        // An impasse the robot stands in or beside (it walked on there after all) is open
        // while it does: the robot's own cell must stay plannable.
        let clear_m = config.inflation_radius_m + g.resolution_m;
        let closed: Vec<Impasse> = impasses
            .iter()
            .filter(|i| (start.x - i.centre[0]).hypot(start.y - i.centre[1]) > i.radius_m + clear_m)
            .copied()
            .collect();
        let reach_cells =
            ((goal_tolerance_m - g.resolution_m).max(0.0) / g.resolution_m + 1e-6) as i64;
        let mut plan_on = |tier: &mut Tier, values: &[f32], config: &PlannerConfig| {
            prepare(tier, window_values, map, values, config, window, &closed)?;
            let prepared = &tier.prepared.as_ref().expect("prepared above").grid;
            let to = takeable_goal(prepared, to, reach_cells);
            Ok::<_, String>(match config.algorithm {
                Algorithm::AStar => planner.plan_remembering(prepared, from, to, &mut tier.memory),
                Algorithm::Dijkstra => planner.plan(prepared, from, to),
            })
        };
        let mut through_likely_collapse = false;
        let mut narrow = false;
        let path = match plan_on(preferred, map.preferred(), config)? {
            Ok(path) => path,
            Err(_) => {
                through_likely_collapse = true;
                match (plan_on(fallback, map.planning(), config)?, config.narrow()) {
                    (Ok(path), _) => path,
                    (Err(e), None) => return Err(explain(e, start, goal)),
                    (Err(e), Some(narrow_config)) => {
                        narrow = true;
                        plan_on(narrow_tier, map.planning(), &narrow_config)?
                            .map_err(|_| explain(e, start, goal))?
                    }
                }
            }
        };
        let lower_left = Position::new(
            g.origin().x + x0 as f64 * g.resolution_m,
            g.origin().y + y0 as f64 * g.resolution_m,
        );
        let cells = path
            .cells
            .iter()
            .map(|c| (c.y + y0) * g.width + c.x + x0)
            .collect::<Vec<usize>>();
        if narrow {
            // The narrow tier plans on the planning scores, so it may or may not cross ground
            // that the preferred scores close: say which, from the path's own cells.
            let (planning, preferred) = (map.planning(), map.preferred());
            through_likely_collapse = cells.iter().any(|&i| preferred[i] < planning[i]);
        }
        let mut waypoints = simplify(&path.cells)
            .into_iter()
            .map(|c| {
                let p = cell_centre(lower_left, g.resolution_m, c);
                [p.x, p.y]
            })
            .collect::<Vec<_>>();
        // The last waypoint is the goal itself rather than its cell's centre (unless the path
        // ends at a cell near it that the footprint can take).
        if let Some(last) = waypoints.last_mut()
            && path.cells.last() == Some(&to)
        {
            *last = [goal.x, goal.y];
        }
        Ok(PlannedPath {
            waypoints,
            cost: path.cost,
            length_m: path.length_m,
            cells,
            through_likely_collapse,
            narrow,
            expanded: path.expanded,
            window,
        })
    }
}

/// `goal` if the footprint can take it on `grid`, else the nearest cell within `reach_cells`
/// of it that it can take, else `goal` (the search then says why not). A goal too close to
/// impassable ground is replaced, and so is a goal on it: the API refuses a goal set on ground
/// known impassable, but the map may find it so later (the edge of a boulder beside the goal),
/// and a goal is reached anywhere within its tolerance.
pub fn takeable_goal(grid: &PreparedGrid, goal: Index, reach_cells: i64) -> Index {
    if grid.class(goal) == Some(CellClass::Free) {
        return goal;
    }
    let mut best: Option<(i64, Index)> = None;
    for dy in -reach_cells..=reach_cells {
        for dx in -reach_cells..=reach_cells {
            let d2 = dx * dx + dy * dy;
            if d2 > reach_cells * reach_cells || best.is_some_and(|(b, _)| b <= d2) {
                continue;
            }
            let (x, y) = (goal.x as i64 + dx, goal.y as i64 + dy);
            if x < 0 || y < 0 {
                continue;
            }
            let cell = Index::new(x as usize, y as usize);
            if grid.class(cell) == Some(CellClass::Free) {
                best = Some((d2, cell));
            }
        }
    }
    best.map_or(goal, |(_, cell)| cell)
}

/// Makes `tier.prepared` the planning grid of `window` on `values` (a layer of `map`) as it is
/// now, with the `closed` impasses impassable: updated over the cells rewritten since it was
/// prepared if it can be, prepared anew otherwise.
fn prepare(
    tier: &mut Tier,
    window_values: &mut Vec<f32>,
    map: &GlobalMap,
    planning: &[f32],
    config: &PlannerConfig,
    window: CellRect,
    impasses: &[Impasse],
) -> Result<(), String> {
    let width = map.geometry().width;
    let (generation, seq) = (map.generation(), map.seq());
    if let Some(p) = tier.prepared.as_mut()
        && p.window == window
        && p.config == *config
        && p.impasses == impasses
        && let Some(rewritten) = map.rewritten_since(p.generation, p.seq)
    {
        let rect = rewritten.intersection(window);
        if !rect.is_empty() {
            copy_rect(planning, width, rect, window_values);
            close_impasses(map, rect, impasses, window_values);
            let in_window = CellRect::new(
                rect.x0 - window.x0,
                rect.y0 - window.y0,
                rect.width,
                rect.height,
            );
            p.grid
                .update(in_window, window_values)
                .map_err(|e| e.to_string())?;
        }
        p.seq = seq;
        return Ok(());
    }
    copy_rect(planning, width, window, window_values);
    close_impasses(map, window, impasses, window_values);
    let grid = TraversabilityGrid {
        width: window.width,
        height: window.height,
        resolution_m: map.geometry().resolution_m,
        values: window_values,
    };
    let grid = PreparedGrid::new(&grid, config).map_err(|e| e.to_string())?;
    tier.prepared = Some(Prepared {
        grid,
        window,
        config: *config,
        generation,
        seq,
        impasses: impasses.to_vec(),
    });
    Ok(())
}

/// Sets the cells of `rect` (copied into `values` row by row) that lie in an impasse to 0.
fn close_impasses(map: &GlobalMap, rect: CellRect, impasses: &[Impasse], values: &mut [f32]) {
    if rect.is_empty() {
        return;
    }
    let g = map.geometry();
    for impasse in impasses {
        let r = impasse.radius_m;
        let (lo, hi) = (
            map.index_of(Position::new(impasse.centre[0] - r, impasse.centre[1] - r)),
            map.index_of(Position::new(impasse.centre[0] + r, impasse.centre[1] + r)),
        );
        // Clamp the disc's box to the map (an index off the map is the map's edge).
        let (x0, y0) = lo.map_or((0, 0), |i| (i.x, i.y));
        let (x1, y1) = hi.map_or((g.width - 1, g.height - 1), |i| (i.x, i.y));
        for y in y0.max(rect.y0)..=y1.min(rect.y1() - 1) {
            for x in x0.max(rect.x0)..=x1.min(rect.x1() - 1) {
                if impasse.contains(g.position_of(Index::new(x, y))) {
                    values[(y - rect.y0) * rect.width + (x - rect.x0)] = 0.0;
                }
            }
        }
    }
}

/// The cells of `rect` of a row-major layer `width` cells wide, row by row, into `out`.
fn copy_rect(layer: &[f32], width: usize, rect: CellRect, out: &mut Vec<f32>) {
    out.clear();
    for y in rect.y0..rect.y1() {
        out.extend_from_slice(&layer[y * width + rect.x0..y * width + rect.x1()]);
    }
}

/// The planner's error, in world terms (its cell indices are the window's).
fn explain(error: PlanError, start: Position, goal: Position) -> String {
    let at = |p: Position| format!("({:.2}, {:.2}) m", p.x, p.y);
    match error {
        PlanError::StartBlocked { .. } => {
            format!("the robot stands on impassable terrain at {}", at(start))
        }
        PlanError::GoalBlocked {
            reason: Blocked::Impassable,
            ..
        } => {
            format!("the goal {} is impassable terrain", at(goal))
        }
        PlanError::GoalBlocked { .. } => format!(
            "the goal {} is too close to impassable terrain for the robot's footprint",
            at(goal)
        ),
        PlanError::Unreachable { .. } => format!(
            "no traversable path from {} to the goal {}: impassable terrain, widened by the \
             robot's footprint, separates them",
            at(start),
            at(goal)
        ),
        other => other.to_string(),
    }
}

/// The path's corners: the first and last cells and every cell where the direction changes.
fn simplify(cells: &[Index]) -> Vec<Index> {
    let mut out = Vec::new();
    let step = |a: Index, b: Index| (b.x as i64 - a.x as i64, b.y as i64 - a.y as i64);
    for (i, &c) in cells.iter().enumerate() {
        let corner =
            i == 0 || i + 1 == cells.len() || step(cells[i - 1], c) != step(c, cells[i + 1]);
        if corner {
            out.push(c);
        }
    }
    out
}

/// Did any cell within `radius_cells` of the path change after `since_seq`?
pub fn changed_under_path(
    map: &GlobalMap,
    path_cells: &[usize],
    since_seq: u64,
    radius_cells: usize,
) -> bool {
    let g = map.geometry();
    let changed = map.changed_at();
    let r = radius_cells as i64;
    // Consecutive path cells are neighbours, so their neighbourhoods overlap heavily; checking
    // every `step`-th cell with a radius grown by `step` covers the same ground for less.
    let step = (radius_cells / 2).max(1);
    let reach = r + step as i64;
    path_cells.iter().step_by(step).any(|&i| {
        let (cx, cy) = ((i % g.width) as i64, (i / g.width) as i64);
        let (x0, x1) = ((cx - reach).max(0), (cx + reach).min(g.width as i64 - 1));
        let (y0, y1) = ((cy - reach).max(0), (cy + reach).min(g.height as i64 - 1));
        (y0..=y1).any(|y| {
            let row = &changed[(y as usize) * g.width..];
            (x0..=x1).any(|x| row[x as usize] > since_seq)
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 10 x 6 m field with a wall across it at x = 5 m, open along a gap of `gap_m` centred
    /// on y = 3 m (set as operator overrides of T = 0).
    fn walled(gap_m: f64) -> GlobalMap {
        let config = crate::config::BaseConfig::default();
        let map_config = crate::config::MapConfig {
            origin_m: [0.0, 0.0],
            size_m: [10.0, 6.0],
            ..config.map.clone()
        };
        let fusion = map_config.fusion(&config.terrain);
        let mut map = GlobalMap::new(&map_config, fusion, 0.5).expect("map");
        // Every cell seen, free (T = 1), then the wall.
        map.set_override(&[], Position::new(0.0, 0.0), Position::new(10.0, 6.0), 1.0);
        let (lo, hi) = (3.0 - gap_m / 2.0, 3.0 + gap_m / 2.0);
        map.set_override(&[], Position::new(4.8, 0.0), Position::new(5.2, lo), 0.0);
        map.set_override(&[], Position::new(4.8, hi), Position::new(5.2, 6.0), 0.0);
        map
    }

    #[test]
    fn a_gap_too_narrow_to_turn_in_is_taken_lengthwise_only_when_no_other_way_exists() {
        let config = PlannerConfig::default();
        let plan = |gap_m: f64| {
            RobotPlanner::default().plan(
                &walled(gap_m),
                &config,
                3.0,
                Position::new(1.0, 3.0),
                Position::new(9.0, 3.0),
                0.3,
            )
        };
        // Wide enough for the conservative disc: the usual plan.
        let wide = plan(1.4).expect("a path through a 1.4 m gap");
        assert!(!wide.narrow);
        // 0.75 m: too narrow for the 0.4 m disc, wide enough for the body lengthwise (0.25 m).
        let narrow = plan(0.75).expect("a path through a 0.75 m gap");
        assert!(narrow.narrow);
        // Nothing here was found collapsing: the narrow path crosses no such ground.
        assert!(!narrow.through_likely_collapse);
        assert!(
            narrow
                .waypoints
                .iter()
                .all(|w| w[0] < 4.8 || w[0] > 5.2 || (w[1] - 3.0).abs() < 0.1)
        );
        // 0.35 m: narrower than twice the narrow radius (0.25 m: the body's half-width and
        // the local margins), so no way even lengthwise; and with the narrow search off,
        // 0.75 m is no way either.
        let closed = plan(0.35).expect_err("no path through a 0.35 m gap");
        assert!(closed.contains("impassable"), "{closed}");
        let off = PlannerConfig {
            narrow_inflation_radius_m: config.inflation_radius_m,
            ..config
        };
        assert!(
            RobotPlanner::default()
                .plan(
                    &walled(0.75),
                    &off,
                    3.0,
                    Position::new(1.0, 3.0),
                    Position::new(9.0, 3.0),
                    0.3
                )
                .is_err()
        );
    }

    /// An impasse on a gap closes it for that robot's planner (every tier), the next way is
    /// taken, and reopening restores the first; a plan kept between calls matches a fresh one.
    #[test]
    fn an_impasse_closes_the_way_the_robot_could_not_pass_until_reopened() {
        let config = PlannerConfig::default();
        // Two narrow gaps (0.75 m: the narrow tier's), at y = 3 and y = 5.
        let mut map = walled(0.75);
        map.set_override(&[], Position::new(4.8, 4.6), Position::new(5.2, 5.4), 1.0);
        let (start, goal) = (Position::new(4.0, 3.0), Position::new(9.0, 3.0));
        let mut planner = RobotPlanner::default();
        let crosses_at = |p: &PlannedPath| {
            let w = &p.waypoints;
            w.windows(2)
                .find(|s| s[0][0] <= 5.0 && s[1][0] >= 5.0)
                .map(|s| {
                    let u = (5.0 - s[0][0]) / (s[1][0] - s[0][0]).max(1e-9);
                    s[0][1] + u * (s[1][1] - s[0][1])
                })
                .expect("the path crosses the wall")
        };
        let first = planner.plan(&map, &config, 3.0, start, goal, 0.3).unwrap();
        assert!((crosses_at(&first) - 3.0).abs() < 0.2, "{first:?}");
        planner.close(Impasse {
            centre: [5.0, 3.0],
            radius_m: 0.3,
        });
        let round = planner.plan(&map, &config, 3.0, start, goal, 0.3).unwrap();
        assert!((crosses_at(&round) - 5.0).abs() < 0.2, "{round:?}");
        // A robot that walked into the impasse after all: open while it stands there.
        let inside = planner
            .plan(&map, &config, 3.0, Position::new(4.9, 3.0), goal, 0.3)
            .expect("a plan from inside the impasse");
        assert!((crosses_at(&inside) - 3.0).abs() < 0.2, "{inside:?}");
        let mut fresh = RobotPlanner::default();
        fresh.close(Impasse {
            centre: [5.0, 3.0],
            radius_m: 0.3,
        });
        assert_eq!(
            fresh
                .plan(&map, &config, 3.0, start, goal, 0.3)
                .unwrap()
                .waypoints,
            round.waypoints
        );
        planner.close(Impasse {
            centre: [5.0, 5.0],
            radius_m: 0.3,
        });
        assert!(planner.plan(&map, &config, 3.0, start, goal, 0.3).is_err());
        assert_eq!(planner.impasses().len(), 2);
        assert!(planner.reopen());
        assert!(!planner.reopen());
        let again = planner.plan(&map, &config, 3.0, start, goal, 0.3).unwrap();
        assert_eq!(again.waypoints, first.waypoints);
    }

    /// A goal just before a wall (nearer to it than the planner's disc) is reached at the
    /// nearest cell the disc can take within the goal's tolerance (the narrow footprint's when
    /// the disc's lie farther); with no tolerance there is no path.
    #[test]
    fn a_goal_just_before_a_wall_is_reached_within_its_tolerance() {
        let config = PlannerConfig::default();
        let map = walled(0.0);
        let start = Position::new(1.0, 3.0);
        let plan = |goal_x: f64, tolerance_m: f64| {
            RobotPlanner::default().plan(
                &map,
                &config,
                3.0,
                start,
                Position::new(goal_x, 3.0),
                tolerance_m,
            )
        };
        // The wall's face at x = 4.8; the disc (0.4 m) keeps the centre west of 4.4.
        let near = plan(4.6, 0.3).expect("a path to within 0.3 m of (4.6, 3)");
        let end = *near.waypoints.last().unwrap();
        assert!(
            end[0] <= 4.4 && (end[0] - 4.6).hypot(end[1] - 3.0) <= 0.25,
            "{end:?}"
        );
        // A goal the disc can take is the last waypoint itself.
        let free = plan(4.0, 0.3).unwrap();
        assert_eq!(free.waypoints.last(), Some(&[4.0, 3.0]));
        // No tolerance: the goal itself or nothing.
        let none = plan(4.6, 0.0).expect_err("no path to (4.6, 3) itself");
        assert!(none.contains("too close to impassable"), "{none}");
        // A goal on the wall itself (the map found it so after the goal was set) is reached
        // within its tolerance too, and refused with the reason when nothing is.
        let on_wall = plan(4.85, 0.6).expect("a path to within 0.6 m of (4.85, 3)");
        let end = *on_wall.waypoints.last().unwrap();
        assert!((end[0] - 4.85).hypot(end[1] - 3.0) <= 0.5, "{end:?}");
        let refused = plan(5.0, 0.3).expect_err("nothing takeable within 0.3 m of (5, 3)");
        assert!(refused.contains("is impassable terrain"), "{refused}");
        assert!(!near.narrow);
        // Nearer still: only the narrow footprint's cells lie within the tolerance.
        let nearer = plan(4.75, 0.3).expect("a path to within 0.3 m of (4.75, 3)");
        let end = *nearer.waypoints.last().unwrap();
        assert!(
            nearer.narrow && (end[0] - 4.75).hypot(end[1] - 3.0) <= 0.25,
            "{end:?}"
        );
    }

    #[test]
    fn simplify_keeps_corners() {
        let cells: Vec<Index> = [(0, 0), (1, 0), (2, 0), (3, 1), (4, 2), (4, 3)]
            .iter()
            .map(|&(x, y)| Index::new(x, y))
            .collect();
        let corners = simplify(&cells);
        assert_eq!(
            corners,
            vec![
                Index::new(0, 0),
                Index::new(2, 0),
                Index::new(4, 2),
                Index::new(4, 3)
            ]
        );
    }
}
