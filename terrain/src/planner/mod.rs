//! Global path planning over a traversability grid (method.md, section 6).
//!
//! The base station replans at the map rate (5 Hz) on grids of about 1200 x 1200 cells, so the
//! work is split in two:
//!
//! - [`PreparedGrid::new`] runs once per map change: it scores every cell, inflates impassable
//!   cells by the robot's footprint radius with an exact Euclidean distance transform, and keeps
//!   the distance field and per-cell move masks.
//! - [`Planner::plan`] runs once per plan: Dijkstra (the paper's) or A*, over flat arrays indexed
//!   by cell id and a bucket queue (Dial's), with scratch buffers kept between calls.
//!
//! The graph, stated once:
//!
//! - Cells are 8-connected. The score of a cell is its traversability `T` clamped to `[0, 1]`, or
//!   [`PlannerConfig::unknown_score`] where `T` is NaN (unknown).
//! - A cell is *impassable* if its score is `<= impassable_threshold`. It is *inflated* if it is
//!   not impassable but its centre lies within `inflation_radius_m` of an impassable cell's centre.
//!   Every other cell is *free* (see [`CellClass`]).
//! - Moving from `a` to a neighbour `b` costs `d(a, b) * (1 + k * (1 - score(b)))`, with `d` the
//!   resolution or the resolution times `sqrt(2)`.
//! - A move into a free cell is allowed; a diagonal one only if both cells beside the diagonal
//!   (the two orthogonal neighbours shared by `a` and `b`) are free too, so that the footprint
//!   never cuts a corner.
//! - A move into an inflated cell is allowed only if it does not decrease the distance to the
//!   nearest impassable cell (and, for a diagonal, neither cell beside it is impassable). This lets
//!   a robot that finds itself too close to an obstacle back away from it, or walk out of a
//!   passage narrower than its footprint along the passage's middle, never closer to an obstacle
//!   than it already is; and it never lets a path enter the inflated zone from outside (every
//!   inflated cell is nearer an obstacle than every free one). A robot at a local maximum of that
//!   distance that is not free (an enclosure whose openings are all narrower than where it
//!   stands) has no path.

mod bucket_queue;
mod memory;
mod prepared;
mod search;
#[cfg(test)]
mod tests;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::grid_map::{CellRect, Index, Position};

pub use memory::GoalMemory;
pub use prepared::{CellClass, NO_OBSTACLE, PreparedGrid, squared_distance_transform};
pub use search::Planner;

/// A traversability grid as plain data, borrowed from whoever owns the map.
///
/// `values` is row-major: the cell at [`Index`] `(x, y)` is `values[y * width + x]`, with `(0, 0)`
/// the lower-left cell. Values are traversability scores in `[0, 1]` (1 is flat, firm ground);
/// NaN means unknown. Values outside `[0, 1]` are clamped, so that an upstream rounding such as
/// `1.0000001` is not an error.
#[derive(Clone, Copy, Debug)]
pub struct TraversabilityGrid<'a> {
    pub width: usize,
    pub height: usize,
    pub resolution_m: f64,
    pub values: &'a [f32],
}

/// Which search [`Planner::plan`] runs. Both return a cheapest path (of the same cost; among
/// paths of equal cost they may pick different ones); they differ in speed only. The default is
/// A*: on the base station's maps it expands a fraction of Dijkstra's cells.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Algorithm {
    /// Dijkstra's algorithm, as in the paper.
    Dijkstra,
    /// A* with the octile-distance heuristic, scaled by the grid's cheapest step factor. The
    /// heuristic is consistent because every move costs at least its length times that factor,
    /// so A* returns the same cost as Dijkstra (up to rounding: within 1e-12 of it, relatively). It expands fewer cells when the path runs roughly
    /// towards the goal, and about as many when obstacles force a long detour.
    #[serde(alias = "astar")]
    #[default]
    AStar,
}

/// Planner settings. Every field has a default, so a configuration file need only name the
/// fields it changes.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PlannerConfig {
    /// The search to run. Default: [`Algorithm::Dijkstra`], the paper's.
    pub algorithm: Algorithm,
    /// `k` in the edge cost `d * (1 + k * (1 - T))`: how many extra metres one metre of
    /// `T = 0` ground is worth. Must be finite and `>= 0`. Default: 3.0 (method.md, section 6).
    pub cost_weight_k: f64,
    /// A cell is impassable if its score is `<= impassable_threshold`. Must be in `[0, 1)`.
    /// Default: 0.05 (method.md, section 6).
    pub impassable_threshold: f64,
    /// The score given to unknown (NaN) cells. Must be in `[0, 1]`. Default: 0.9. The world
    /// starts unknown: a pessimistic score would make every early plan hug the little ground seen
    /// so far, or fail outright. At 0.9 (step factor 1.3 with `k = 3`) a plan crosses unknown
    /// ground readily, yet still prefers ground seen to be good when the detour is short. A score
    /// `<= impassable_threshold` makes unknown cells impassable, for a cautious operator.
    pub unknown_score: f64,
    /// The robot's footprint radius: cells whose centre lies within this distance of an
    /// impassable cell's centre are inflated (see the module documentation). Must be finite and
    /// `>= 0`. Default: 0.4 m: the default body's half-diagonal (0.36 m for 0.65 x 0.31 m) plus
    /// half a 5 cm cell, so that a robot on the path can turn in place without a corner (a foot)
    /// swinging onto an impassable cell. At 0.35 m the body centre may pass 0.35 m from a soft
    /// patch, and a turn there put a foot on it.
    pub inflation_radius_m: f64,
    /// When no path exists with `inflation_radius_m`, one is sought with this radius instead: a
    /// way the body fits through lengthwise, where it cannot turn in place. The robot's own local
    /// planner and shield, which sweep the exact box, decide whether and how it goes there; the
    /// conservative disc stays the rule wherever it finds a path. Must be finite and `>= 0`; at
    /// or above `inflation_radius_m` there is no such second search. Default 0.25 m: half the
    /// default body's width (0.155 m), the local planner's margin (0.03 m), one 5 cm cell of the
    /// map's rasterisation and the shield's margin (0.015 m). A ford narrowed to about 1.1 m by
    /// collapsing verdicts at both rims (`ditch-ford`, camera noise doubled, seed 8) had no path
    /// at 0.4 m, and a field of boulders 0.5-1.3 m apart (`boulder-forest`) none at 0.3 m: both
    /// ended a false `no_path`.
    pub narrow_inflation_radius_m: f64,
    /// Paths keep this far from impassable cells where they can: entering a cell whose centre
    /// lies nearer than this to an impassable cell's costs up to `comfort_cost` more per metre,
    /// rising linearly from 0 here to all of it at `inflation_radius_m` (the way Nav2's
    /// inflation layer decays cost beyond the inscribed radius). It closes no gap: it only
    /// prefers the middle of one. Default 0.6 m: the room the robot needs to turn in place
    /// beside a hazard on its own map (its half-diagonal 0.36 m, the local planner's margins,
    /// and the 0.1 m hazard margin around questionable ground, which the global map does not
    /// mark): a path along a bank at the inflation radius leaves a robot on it only straight
    /// on or straight back. Must be finite and `>= 0`; at or below `inflation_radius_m`, no cost.
    pub comfort_radius_m: f64,
    /// The extra cost per metre of the cells nearest to impassable ground (see
    /// `comfort_radius_m`), in metres of flat ground. Must be finite and `>= 0`; 0 turns it off.
    /// Default 1.0: it ends the stalls beside a bank of the sweep (`long-stream` seeds 2 and 8
    /// stood pinned beside the stream without it). Alone it led `ditch-ford` along the ford's
    /// hidden edge, where a foot fell beside a touch that held (stop 26); with feet only
    /// between touches (the agent's `ProbingConfig::between_touches_m`) those feet are refused
    /// (RELIABILITY.md, stop 27).
    pub comfort_cost: f64,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self {
            algorithm: Algorithm::AStar,
            cost_weight_k: 3.0,
            impassable_threshold: 0.05,
            unknown_score: 0.9,
            inflation_radius_m: 0.4,
            narrow_inflation_radius_m: 0.25,
            comfort_radius_m: 0.6,
            comfort_cost: 1.0,
        }
    }
}

impl PlannerConfig {
    /// Checks every field against its documented range.
    pub fn validate(&self) -> Result<(), PrepareError> {
        let check = |field: &'static str, value: f64, ok: bool, expected: &'static str| {
            if ok {
                Ok(())
            } else {
                Err(PrepareError::InvalidConfig {
                    field,
                    value,
                    expected,
                })
            }
        };
        let k = self.cost_weight_k;
        check(
            "cost_weight_k",
            k,
            k.is_finite() && k >= 0.0,
            "a finite number >= 0",
        )?;
        let t = self.impassable_threshold;
        check(
            "impassable_threshold",
            t,
            (0.0..1.0).contains(&t),
            "a number in [0, 1)",
        )?;
        let u = self.unknown_score;
        check(
            "unknown_score",
            u,
            (0.0..=1.0).contains(&u),
            "a number in [0, 1]",
        )?;
        let r = self.inflation_radius_m;
        check(
            "inflation_radius_m",
            r,
            r.is_finite() && r >= 0.0,
            "a finite number >= 0",
        )?;
        let r = self.narrow_inflation_radius_m;
        check(
            "narrow_inflation_radius_m",
            r,
            r.is_finite() && r >= 0.0,
            "a finite number >= 0",
        )?;
        let c = self.comfort_radius_m;
        check(
            "comfort_radius_m",
            c,
            c.is_finite() && c >= 0.0,
            "a finite number >= 0",
        )?;
        let c = self.comfort_cost;
        check(
            "comfort_cost",
            c,
            c.is_finite() && c >= 0.0,
            "a finite number >= 0",
        )
    }

    /// The settings of the second search through narrow ways (see
    /// [`PlannerConfig::narrow_inflation_radius_m`]); None when there is none.
    pub fn narrow(&self) -> Option<PlannerConfig> {
        (self.narrow_inflation_radius_m < self.inflation_radius_m).then_some(PlannerConfig {
            inflation_radius_m: self.narrow_inflation_radius_m,
            ..*self
        })
    }

    /// The extra cost per metre of entering a passable cell whose centre lies `distance_m` from
    /// the nearest impassable cell's centre (see [`PlannerConfig::comfort_radius_m`]).
    pub fn comfort_extra(&self, distance_m: f64) -> f64 {
        let (inner, outer) = (self.inflation_radius_m, self.comfort_radius_m);
        if self.comfort_cost <= 0.0 || outer <= inner || distance_m >= outer {
            return 0.0;
        }
        self.comfort_cost * ((outer - distance_m) / (outer - inner)).min(1.0)
    }
}

/// Why a grid and configuration could not be prepared for planning.
#[derive(Clone, Debug, Error, PartialEq)]
#[non_exhaustive]
pub enum PrepareError {
    #[error("traversability grid is {width} x {height} cells, so it needs {expected} values, but it has {actual}", expected = width.saturating_mul(*height))]
    ValueCount {
        width: usize,
        height: usize,
        actual: usize,
    },
    #[error("traversability grid is empty ({width} x {height} cells)")]
    Empty { width: usize, height: usize },
    #[error("traversability grid of {width} x {height} cells is too large to plan on (at most {max} cells)", max = prepared::MAX_CELLS)]
    TooLarge { width: usize, height: usize },
    #[error("grid resolution must be a finite number of metres > 0, got {resolution_m}")]
    InvalidResolution { resolution_m: f64 },
    #[error("an update of cells {}..{} x {}..{} reaches outside the {width} x {height} cell grid", rect.x0, rect.x1(), rect.y0, rect.y1())]
    UpdateOutside {
        rect: CellRect,
        width: usize,
        height: usize,
    },
    #[error("planner config: {field} = {value} is invalid (expected {expected})")]
    InvalidConfig {
        field: &'static str,
        value: f64,
        expected: &'static str,
    },
}

/// Why a goal cell cannot be planned to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum Blocked {
    /// The cell itself is impassable.
    Impassable,
    /// The cell is passable, but the robot's footprint centred there would overlap impassable
    /// terrain.
    WithinFootprint,
}

/// Why no path was returned.
#[derive(Clone, Copy, Debug, Error, PartialEq)]
#[non_exhaustive]
pub enum PlanError {
    #[error("start cell ({}, {}) is outside the {width} x {height} cell map", start.x, start.y)]
    StartOutside {
        start: Index,
        width: usize,
        height: usize,
    },
    #[error("goal cell ({}, {}) is outside the {width} x {height} cell map", goal.x, goal.y)]
    GoalOutside {
        goal: Index,
        width: usize,
        height: usize,
    },
    #[error("start cell ({}, {}) is impassable terrain, so no path can leave it", start.x, start.y)]
    StartBlocked { start: Index },
    #[error("goal cell ({}, {}) {}", goal.x, goal.y, match reason {
        Blocked::Impassable => "is impassable terrain",
        Blocked::WithinFootprint => "is too close to impassable terrain for the robot's footprint; pick a goal farther from obstacles",
    })]
    GoalBlocked { goal: Index, reason: Blocked },
    #[error("no traversable path from start cell ({}, {}) to goal cell ({}, {}): impassable terrain, widened by the robot's footprint, separates them", start.x, start.y, goal.x, goal.y)]
    Unreachable { start: Index, goal: Index },
}

/// A cheapest path, from the start cell to the goal cell inclusive.
#[derive(Clone, Debug, PartialEq)]
pub struct Path {
    /// The cells visited, start first, goal last; successive cells are 8-neighbours.
    pub cells: Vec<Index>,
    /// The sum of the edge costs `d * (1 + k * (1 - T))`: metres, weighted by how hard the ground
    /// is. Equal to `length_m` on ground of `T = 1` throughout.
    pub cost: f64,
    /// The path's length along the cell centres.
    pub length_m: f64,
    /// How many cell expansions the search made (a cell reopened by A* counts twice): a measure
    /// of its work, for tuning and benchmarks.
    pub expanded: usize,
    /// The resolution of the grid the path was planned on.
    pub resolution_m: f64,
}

impl Path {
    /// The centres of the path's cells in the world frame, given the world position of the
    /// grid's lower-left corner (the outer corner of cell `(0, 0)`, not its centre).
    pub fn waypoints(&self, lower_left_corner: Position) -> Vec<Position> {
        self.cells
            .iter()
            .map(|&cell| cell_centre(lower_left_corner, self.resolution_m, cell))
            .collect()
    }
}

/// The world position of a cell's centre, given the world position of the grid's lower-left
/// corner (the outer corner of cell `(0, 0)`).
pub fn cell_centre(lower_left_corner: Position, resolution_m: f64, cell: Index) -> Position {
    Position::new(
        lower_left_corner.x + (cell.x as f64 + 0.5) * resolution_m,
        lower_left_corner.y + (cell.y as f64 + 0.5) * resolution_m,
    )
}
