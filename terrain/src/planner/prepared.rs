//! `PreparedGrid`: the per-map-change half of planning (scores, inflation, move masks).

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};

use super::{PlannerConfig, PrepareError, TraversabilityGrid};
use crate::grid_map::{CellRect, Index};

/// Cell ids are stored as `u32` (parents, queue entries) to halve the search's memory traffic;
/// one id value is kept free as the "no parent" marker.
pub(crate) const MAX_CELLS: usize = u32::MAX as usize - 1;

/// The squared distance the distance transform gives a cell with no impassable cell anywhere in
/// the grid.
pub const NO_OBSTACLE: u32 = u32::MAX;

/// Squared distances that do not fit in a `u32` are stored as this; such cells are never
/// inflated (see `inflated_limit_sq`), so the escape rule never compares two of them.
const SATURATED: u32 = u32::MAX - 1;

/// The clearance stored for every cell farther than the footprint radius from impassable
/// terrain. The planner needs no more (such cells are free, whatever their distance), and it is
/// what lets [`PreparedGrid::update`] recompute clearances from the obstacles nearby alone.
const FAR: u32 = SATURATED;

/// How many of its latest updates a grid remembers for the plans that follow them.
const CHANGE_LOG: usize = 64;

/// Grid identities, so that costs computed on one grid are never used on another.
static NEXT_GRID_ID: AtomicU64 = AtomicU64::new(1);

/// The eight moves as `(dx, dy)` in cells: the four orthogonal ones first, then the diagonals.
pub(super) const MOVES: [(isize, isize); 8] = [
    (1, 0),
    (-1, 0),
    (0, 1),
    (0, -1),
    (1, 1),
    (-1, 1),
    (1, -1),
    (-1, -1),
];

/// `MOVES[d]` is a diagonal move for `d >= FIRST_DIAGONAL`.
pub(super) const FIRST_DIAGONAL: usize = 4;

/// Division of cell ids by the grid's width, by a multiplication (Lemire, Kaser and Kurz,
/// "Faster Remainder by Direct Computation", 2019): exact for every id and width below 2^32,
/// and several times faster than a hardware division, which the searches would otherwise do
/// once per cell.
#[derive(Clone, Copy, Debug)]
pub(super) struct WidthDivider {
    magic: u64,
    width: u32,
}

impl WidthDivider {
    pub(super) fn new(width: usize) -> Self {
        let width = u32::try_from(width.max(1)).expect("grid width fits in u32 (see MAX_CELLS)");
        Self {
            magic: (u64::MAX / u64::from(width)).wrapping_add(1),
            width,
        }
    }

    /// `(id % width, id / width)`.
    #[inline]
    pub(super) fn coordinates(&self, id: usize) -> (usize, usize) {
        if self.width == 1 {
            return (0, id); // the magic number would be 2^64
        }
        let id = id as u32;
        let y = ((u128::from(self.magic) * u128::from(id)) >> 64) as u32;
        ((id - y * self.width) as usize, y as usize)
    }
}

/// What a cell is to the planner; see the `planner` module documentation for the rules.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CellClass {
    /// Passable, and farther than the footprint radius from every impassable cell.
    Free,
    /// Passable, but within the footprint radius of an impassable cell: a path may only leave it.
    Inflated,
    /// Score `<= impassable_threshold`: never entered.
    Impassable,
}

/// A traversability grid scored and inflated for one [`PlannerConfig`], ready for any number of
/// plans. Build one per map change, or update it ([`PreparedGrid::update`]); it owns its data,
/// so the map may change under it. A clone is another grid: it gets its own identity, so that a
/// [`GoalMemory`](super::GoalMemory) following one never takes the other's updates for its own.
#[derive(Debug)]
pub struct PreparedGrid {
    pub(super) width: usize,
    pub(super) height: usize,
    pub(super) resolution_m: f64,
    pub(super) config: PlannerConfig,
    /// Per cell, `1 + k * (1 - score)` plus the comfort cost of its clearance
    /// ([`PlannerConfig::comfort_extra`]): the cost of entering it per metre moved. Rounded to
    /// `f32` (relative error below 6e-8) to halve the memory traffic of the search's inner loop.
    pub(super) step_factor: Vec<f32>,
    /// Per cell, `1 + k * (1 - score)` alone (what an update of the clearance starts from).
    pub(super) score_factor: Vec<f32>,
    /// Per cell, the squared distance in cells² from its centre to the nearest impassable cell's
    /// centre: 0 on impassable cells, exact up to `kept_limit_sq`, and `FAR` beyond.
    pub(super) clearance_sq: Vec<u32>,
    /// Passable cells with `clearance_sq <= inflated_limit_sq` are inflated.
    pub(super) inflated_limit_sq: u32,
    /// Clearances are kept exact up to this (the larger of the inflation and comfort radii).
    pub(super) kept_limit_sq: u32,
    /// Per cell, bit `d` is set if the move `MOVES[d]` leads to a free cell and, for a diagonal,
    /// both cells beside it are free. The search's inner loop reads only this and `step_factor`.
    pub(super) free_moves: Vec<u8>,
    /// Per cell `a`, bit `d` is set if the cell `a - MOVES[d]` is passable and its free move
    /// `MOVES[d]` leads into `a`: the free moves into `a`, for searches that run backwards.
    pub(super) free_moves_in: Vec<u8>,
    /// The smallest `step_factor` of any passable cell: every move costs at least its length
    /// times this, which makes the scaled octile heuristic consistent.
    pub(super) min_step_factor: f64,
    /// The largest `step_factor` of any passable cell.
    pub(super) max_step_factor: f64,
    /// This grid's identity (unique in the process) and how many updates it has had.
    pub(super) id: u64,
    pub(super) revision: u64,
    /// The latest updates: `(revision, cells whose moves may have changed)`, oldest first.
    pub(super) changes: VecDeque<(u64, CellRect)>,
}

impl Clone for PreparedGrid {
    fn clone(&self) -> Self {
        Self {
            width: self.width,
            height: self.height,
            resolution_m: self.resolution_m,
            config: self.config,
            step_factor: self.step_factor.clone(),
            score_factor: self.score_factor.clone(),
            clearance_sq: self.clearance_sq.clone(),
            inflated_limit_sq: self.inflated_limit_sq,
            kept_limit_sq: self.kept_limit_sq,
            free_moves: self.free_moves.clone(),
            free_moves_in: self.free_moves_in.clone(),
            min_step_factor: self.min_step_factor,
            max_step_factor: self.max_step_factor,
            id: NEXT_GRID_ID.fetch_add(1, Ordering::Relaxed),
            revision: self.revision,
            changes: VecDeque::new(),
        }
    }
}

/// A cell's score, as the planner reads a traversability value: NaN is unknown.
fn score_of(value: f32, config: &PlannerConfig) -> (bool, f32) {
    let score = if value.is_nan() {
        config.unknown_score
    } else {
        f64::from(value).clamp(0.0, 1.0)
    };
    let blocked = score <= config.impassable_threshold;
    (blocked, (1.0 + config.cost_weight_k * (1.0 - score)) as f32)
}

/// The comfort cost per metre of a cell of clearance `sq` (cells²; see
/// [`PlannerConfig::comfort_extra`]); none on impassable cells, which are never entered.
fn comfort_of(sq: u32, resolution_m: f64, config: &PlannerConfig) -> f32 {
    if sq == 0 || sq >= FAR || config.comfort_cost <= 0.0 {
        return 0.0;
    }
    config.comfort_extra(f64::from(sq).sqrt() * resolution_m) as f32
}

impl PreparedGrid {
    /// Scores, inflates and indexes `grid` for planning with `config`. O(cells).
    pub fn new(
        grid: &TraversabilityGrid<'_>,
        config: &PlannerConfig,
    ) -> Result<Self, PrepareError> {
        config.validate()?;
        let TraversabilityGrid {
            width,
            height,
            resolution_m,
            values,
        } = *grid;
        if !(resolution_m.is_finite() && resolution_m > 0.0) {
            return Err(PrepareError::InvalidResolution { resolution_m });
        }
        if width == 0 || height == 0 {
            return Err(PrepareError::Empty { width, height });
        }
        let cells = width
            .checked_mul(height)
            .filter(|&cells| cells <= MAX_CELLS)
            .ok_or(PrepareError::TooLarge { width, height })?;
        if values.len() != cells {
            return Err(PrepareError::ValueCount {
                width,
                height,
                actual: values.len(),
            });
        }

        let mut impassable = Vec::with_capacity(cells);
        let mut step_factor = Vec::with_capacity(cells);
        let mut min_step_factor = f64::INFINITY;
        let mut max_step_factor: f64 = 1.0;
        for &value in values {
            let (blocked, factor) = score_of(value, config);
            if !blocked {
                min_step_factor = min_step_factor.min(f64::from(factor));
                max_step_factor = max_step_factor.max(f64::from(factor));
            }
            impassable.push(blocked);
            step_factor.push(factor);
        }

        let inflated_limit_sq = inflated_limit_sq(config.inflation_radius_m / resolution_m);
        // Clearances beyond the inflation matter only to a comfort cost.
        let kept_limit_sq = if config.comfort_cost > 0.0 {
            inflated_limit_sq.max(self::inflated_limit_sq(
                config.comfort_radius_m / resolution_m,
            ))
        } else {
            inflated_limit_sq
        };
        let mut clearance_sq = squared_distance_transform(width, height, &impassable);
        for sq in &mut clearance_sq {
            if *sq > kept_limit_sq {
                *sq = FAR;
            }
        }
        let score_factor = step_factor.clone();
        for (id, factor) in step_factor.iter_mut().enumerate() {
            let extra = comfort_of(clearance_sq[id], resolution_m, config);
            *factor += extra;
            if extra > 0.0 {
                max_step_factor = max_step_factor.max(f64::from(*factor));
            }
        }
        let mut prepared = Self {
            width,
            height,
            resolution_m,
            config: *config,
            step_factor,
            score_factor,
            clearance_sq,
            inflated_limit_sq,
            kept_limit_sq,
            free_moves: Vec::new(),
            free_moves_in: Vec::new(),
            min_step_factor: if min_step_factor.is_finite() {
                min_step_factor
            } else {
                1.0
            },
            max_step_factor,
            id: NEXT_GRID_ID.fetch_add(1, Ordering::Relaxed),
            revision: 0,
            changes: VecDeque::new(),
        };
        prepared.free_moves = prepared.compute_free_moves();
        prepared.free_moves_in = vec![0; cells];
        prepared.refresh_free_moves_in(CellRect::new(0, 0, width, height));
        Ok(prepared)
    }

    /// Re-reads the cells of `rect` from `values` (row-major, `rect.width * rect.height` of
    /// them, with the meaning of [`TraversabilityGrid::values`]), as if the grid had been
    /// prepared anew from the changed map: the scores, the inflation and the move masks around
    /// the rectangle are recomputed, in time proportional to its area grown by the footprint
    /// radius. The cheapest and dearest step factors (which size the search's buckets and scale
    /// its heuristic) only widen, so they stay bounds.
    ///
    /// Plans that keep costs between plans on this grid ([`Planner::plan_remembering`]) find
    /// the update in the grid's change log and repair their costs.
    ///
    /// [`Planner::plan_remembering`]: super::Planner::plan_remembering
    pub fn update(&mut self, rect: CellRect, values: &[f32]) -> Result<(), PrepareError> {
        let (width, height) = (self.width, self.height);
        if rect.x1() > width || rect.y1() > height {
            return Err(PrepareError::UpdateOutside {
                rect,
                width,
                height,
            });
        }
        if values.len() != rect.width * rect.height {
            return Err(PrepareError::ValueCount {
                width: rect.width,
                height: rect.height,
                actual: values.len(),
            });
        }
        if rect.is_empty() {
            return Ok(());
        }
        let config = self.config;
        let mut blocked_in_rect = Vec::with_capacity(values.len());
        for (k, &value) in values.iter().enumerate() {
            let (x, y) = (rect.x0 + k % rect.width, rect.y0 + k / rect.width);
            let (blocked, factor) = score_of(value, &config);
            if !blocked {
                self.min_step_factor = self.min_step_factor.min(f64::from(factor));
                self.max_step_factor = self.max_step_factor.max(f64::from(factor));
            }
            blocked_in_rect.push(blocked);
            self.score_factor[y * width + x] = factor;
            self.step_factor[y * width + x] = factor;
        }

        // A cell's stored clearance depends only on the impassable cells within the footprint
        // radius, so the cells within it of the rectangle may change (`near`), and the distance
        // transform needs the impassable cells within it of those (`reach`).
        let radius = f64::from(self.kept_limit_sq).sqrt().ceil() as usize;
        let near = rect.grown(radius, width, height);
        let reach = near.grown(radius, width, height);
        let mut obstacle = Vec::with_capacity(reach.width * reach.height);
        for y in reach.y0..reach.y1() {
            for x in reach.x0..reach.x1() {
                obstacle.push(if rect.contains(x, y) {
                    blocked_in_rect[(y - rect.y0) * rect.width + x - rect.x0]
                } else {
                    self.clearance_sq[y * width + x] == 0
                });
            }
        }
        let local = squared_distance_transform(reach.width, reach.height, &obstacle);
        for y in near.y0..near.y1() {
            for x in near.x0..near.x1() {
                let sq = local[(y - reach.y0) * reach.width + x - reach.x0];
                let id = y * width + x;
                let sq = if sq > self.kept_limit_sq { FAR } else { sq };
                self.clearance_sq[id] = sq;
                let extra = comfort_of(sq, self.resolution_m, &config);
                self.step_factor[id] = self.score_factor[id] + extra;
                if extra > 0.0 && sq != 0 {
                    self.max_step_factor =
                        self.max_step_factor.max(f64::from(self.step_factor[id]));
                }
            }
        }

        // A move mask reads the classes of the cell's neighbours.
        let masks = near.grown(1, width, height);
        for y in masks.y0..masks.y1() {
            for x in masks.x0..masks.x1() {
                self.free_moves[y * width + x] = self.free_moves_at(x, y);
            }
        }
        self.refresh_free_moves_in(masks.grown(1, width, height));
        self.revision += 1;
        if self.changes.len() == CHANGE_LOG {
            self.changes.pop_front();
        }
        self.changes.push_back((self.revision, masks));
        Ok(())
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    pub fn resolution_m(&self) -> f64 {
        self.resolution_m
    }

    pub fn config(&self) -> &PlannerConfig {
        &self.config
    }

    pub fn contains(&self, cell: Index) -> bool {
        cell.x < self.width && cell.y < self.height
    }

    /// The cell's class, or `None` outside the grid.
    pub fn class(&self, cell: Index) -> Option<CellClass> {
        self.id(cell).map(|id| self.class_of(id))
    }

    /// The distance from the cell's centre to the nearest impassable cell's centre: 0 on an
    /// impassable cell, exact up to the larger of the footprint and comfort radii, and infinite
    /// beyond (the planner needs no more); `None` outside the grid.
    pub fn clearance_m(&self, cell: Index) -> Option<f64> {
        self.id(cell).map(|id| match self.clearance_sq[id] {
            FAR => f64::INFINITY,
            sq => f64::from(sq).sqrt() * self.resolution_m,
        })
    }

    /// The cost per metre of entering the cell, `1 + k * (1 - score)` plus its comfort cost, as
    /// the planner charges it; `None` outside the grid.
    pub fn step_factor(&self, cell: Index) -> Option<f64> {
        self.id(cell).map(|id| f64::from(self.step_factor[id]))
    }

    /// The cost of moving from `from` to `to`, or `None` if the move is not allowed (not an
    /// 8-neighbour move, outside the grid, or forbidden by the rules in the module documentation).
    pub fn edge_cost(&self, from: Index, to: Index) -> Option<f64> {
        let a = self.id(from)?;
        let b = self.id(to)?;
        let dx = to.x as isize - from.x as isize;
        let dy = to.y as isize - from.y as isize;
        let d = MOVES.iter().position(|&step| step == (dx, dy))?;
        self.move_allowed(from.x, from.y, a, d)
            .then(|| self.step_length_m(d) * f64::from(self.step_factor[b]))
    }

    pub(super) fn id(&self, cell: Index) -> Option<usize> {
        self.contains(cell).then_some(cell.y * self.width + cell.x)
    }

    pub(super) fn class_of(&self, id: usize) -> CellClass {
        match self.clearance_sq[id] {
            0 => CellClass::Impassable,
            sq if sq <= self.inflated_limit_sq => CellClass::Inflated,
            _ => CellClass::Free,
        }
    }

    pub(super) fn step_length_m(&self, d: usize) -> f64 {
        if d >= FIRST_DIAGONAL {
            self.resolution_m * std::f64::consts::SQRT_2
        } else {
            self.resolution_m
        }
    }

    /// The neighbour id if the move `MOVES[d]` from cell `a` at `(x, y)` is an escape move: into
    /// an inflated cell at least as far from impassable terrain as `a`, and for a diagonal, with
    /// neither cell beside it impassable. Only cells inside the inflated zone have escape moves.
    pub(super) fn escape_allowed(&self, x: usize, y: usize, a: usize, d: usize) -> Option<usize> {
        let (dx, dy) = MOVES[d];
        let bx = x.checked_add_signed(dx).filter(|&bx| bx < self.width)?;
        let by = y.checked_add_signed(dy).filter(|&by| by < self.height)?;
        let b = by * self.width + bx;
        let clearance_b = self.clearance_sq[b];
        if self.class_of(b) != CellClass::Inflated || clearance_b < self.clearance_sq[a] {
            return None;
        }
        if d >= FIRST_DIAGONAL {
            let beside_x = y * self.width + bx;
            let beside_y = by * self.width + x;
            if self.clearance_sq[beside_x] == 0 || self.clearance_sq[beside_y] == 0 {
                return None;
            }
        }
        Some(b)
    }

    /// The cell from which the move `MOVES[d]` leads to `(x, y)`, as `(x, y, id)`, if it is in
    /// the grid.
    fn before(&self, x: usize, y: usize, d: usize) -> Option<(usize, usize, usize)> {
        let (dx, dy) = MOVES[d];
        let px = x.checked_add_signed(-dx).filter(|&px| px < self.width)?;
        let py = y.checked_add_signed(-dy).filter(|&py| py < self.height)?;
        Some((px, py, py * self.width + px))
    }

    /// Calls `f(p, d)` for every allowed move into cell `a`, from `p` by `MOVES[d]`: the free
    /// moves (`free_moves_in`) and, into an inflated cell, the escapes. The backward searches
    /// (building and repairing a `GoalMemory`) walk the graph with it.
    #[inline]
    pub(super) fn for_each_move_into(&self, a: usize, mut f: impl FnMut(usize, usize)) {
        let mut mask = self.free_moves_in[a];
        while mask != 0 {
            let d = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            let (dx, dy) = MOVES[d];
            f(a.wrapping_add_signed(-(dy * self.width as isize + dx)), d);
        }
        if self.class_of(a) == CellClass::Inflated {
            let (ax, ay) = (a % self.width, a / self.width);
            for d in 0..MOVES.len() {
                if let Some((px, py, p)) = self.before(ax, ay, d)
                    && self.class_of(p) == CellClass::Inflated
                    && self.escape_allowed(px, py, p, d) == Some(a)
                {
                    f(p, d);
                }
            }
        }
    }

    /// Whether the move `MOVES[d]` from cell `a` at `(x, y)` is allowed (a free move or an
    /// escape).
    pub(super) fn move_allowed(&self, x: usize, y: usize, a: usize, d: usize) -> bool {
        self.free_moves[a] & (1 << d) != 0
            || (self.class_of(a) == CellClass::Inflated
                && self.escape_allowed(x, y, a, d).is_some())
    }

    /// Recomputes `free_moves_in` over `rect` from `free_moves`: every free move of a passable
    /// cell within one cell of `rect` is marked on the cell it enters, if that lies in `rect`.
    fn refresh_free_moves_in(&mut self, rect: CellRect) {
        let width = self.width;
        for y in rect.y0..rect.y1() {
            self.free_moves_in[y * width + rect.x0..y * width + rect.x1()].fill(0);
        }
        let offsets = MOVES.map(|(dx, dy)| dy * width as isize + dx);
        let from = rect.grown(1, width, self.height);
        for y in from.y0..from.y1() {
            for x in from.x0..from.x1() {
                let p = y * width + x;
                if self.clearance_sq[p] == 0 {
                    continue; // never expanded, so its moves are never made
                }
                // Every neighbour of a cell of `rect` off its border is in `rect`: only the
                // cells on and around the border need their moves' ends checked.
                let inner = x > rect.x0 && x + 1 < rect.x1() && y > rect.y0 && y + 1 < rect.y1();
                let mut mask = self.free_moves[p];
                while mask != 0 {
                    let d = mask.trailing_zeros() as usize;
                    mask &= mask - 1;
                    // A free move stays inside the grid.
                    let (dx, dy) = MOVES[d];
                    if inner || rect.contains(x.wrapping_add_signed(dx), y.wrapping_add_signed(dy))
                    {
                        self.free_moves_in[p.wrapping_add_signed(offsets[d])] |= 1 << d;
                    }
                }
            }
        }
    }

    /// The free-move mask of one cell (see `free_moves`), with bounds checks; the same as
    /// `compute_free_moves` gives it.
    fn free_moves_at(&self, x: usize, y: usize) -> u8 {
        let free = |dx: isize, dy: isize| match (x.checked_add_signed(dx), y.checked_add_signed(dy))
        {
            (Some(nx), Some(ny)) if nx < self.width && ny < self.height => {
                self.class_of(ny * self.width + nx) == CellClass::Free
            }
            _ => false,
        };
        let mut mask = 0u8;
        for (d, &(dx, dy)) in MOVES.iter().enumerate() {
            let allowed = free(dx, dy) && (d < FIRST_DIAGONAL || (free(dx, 0) && free(0, dy)));
            mask |= u8::from(allowed) << d;
        }
        mask
    }

    fn compute_free_moves(&self) -> Vec<u8> {
        let (width, height) = (self.width, self.height);
        // The free flags with a border of non-free cells, so that no neighbour needs a bounds
        // check and the masks come out of plain loads and ANDs.
        let stride = width + 2;
        let mut free = vec![0u8; stride * (height + 2)];
        for y in 0..height {
            for x in 0..width {
                free[(y + 1) * stride + x + 1] =
                    u8::from(self.class_of(y * width + x) == CellClass::Free);
            }
        }
        // The flag at `MOVES[d]` from padded cell `p`.
        let at = |p: usize, d: usize| {
            let (dx, dy) = MOVES[d];
            free[p.wrapping_add_signed(dy * stride as isize + dx)]
        };
        let mut masks = Vec::with_capacity(width * height);
        for y in 0..height {
            for x in 0..width {
                let p = (y + 1) * stride + x + 1;
                let mut mask = 0u8;
                for (d, &(dx, dy)) in MOVES.iter().enumerate() {
                    let mut allowed = at(p, d);
                    if d >= FIRST_DIAGONAL {
                        // The orthogonal moves (dx, 0) and (0, dy), found by their index.
                        let beside_x = if dx > 0 { 0 } else { 1 };
                        let beside_y = if dy > 0 { 2 } else { 3 };
                        allowed &= at(p, beside_x) & at(p, beside_y);
                    }
                    mask |= allowed << d;
                }
                masks.push(mask);
            }
        }
        masks
    }
}

/// The largest squared distance, in cells², that counts as "within the radius". The relative
/// tolerance of 1e-9 makes a radius that is a whole number of cells in decimal count its boundary
/// cell as the user expects: `0.35 / 0.05` is `6.999999999999999` in binary floating point.
pub(crate) fn inflated_limit_sq(radius_cells: f64) -> u32 {
    let limit = (radius_cells * radius_cells * (1.0 + 1e-9)).floor();
    // Clamped below `SATURATED` so that no cell whose distance was saturated counts as inflated.
    limit.min(f64::from(SATURATED - 1)) as u32
}

/// The exact squared Euclidean distance, in cells², from every cell centre to the nearest
/// `obstacle` cell centre (`NO_OBSTACLE` if there is none), in O(cells).
///
/// Felzenszwalb and Huttenlocher, "Distance Transforms of Sampled Functions" (2012): the 2-D
/// transform is a 1-D pass along y and then, on its output, the lower envelope of parabolas along
/// x. The y pass runs row by row over all columns at once so that it reads memory in order.
pub fn squared_distance_transform(width: usize, height: usize, obstacle: &[bool]) -> Vec<u32> {
    // Pass 1: the distance along y to the nearest obstacle in the same column, in cells.
    let mut column = vec![NO_OBSTACLE; width * height];
    for y in 0..height {
        for x in 0..width {
            let id = y * width + x;
            column[id] = if obstacle[id] {
                0
            } else if y == 0 {
                NO_OBSTACLE
            } else {
                column[id - width].saturating_add(1)
            };
        }
    }
    for y in (0..height.saturating_sub(1)).rev() {
        for x in 0..width {
            let id = y * width + x;
            column[id] = column[id].min(column[id + width].saturating_add(1));
        }
    }

    // Pass 2: along x. A column without obstacle gets a sentinel larger than any real squared
    // distance in the grid; all values stay integers below 2^53, so the arithmetic is exact.
    let sentinel = 2.0 * (width as f64 + height as f64).powi(2) + 1.0;
    let mut out = vec![NO_OBSTACLE; width * height];
    let mut f = vec![0.0; width];
    let mut d = vec![0.0; width];
    let mut envelope = Envelope::with_capacity(width);
    for y in 0..height {
        let row = y * width..(y + 1) * width;
        for (fx, &c) in f.iter_mut().zip(&column[row.clone()]) {
            *fx = if c == NO_OBSTACLE {
                sentinel
            } else {
                f64::from(c).powi(2)
            };
        }
        envelope.transform(&f, &mut d);
        for (o, &dx) in out[row].iter_mut().zip(&d) {
            *o = if dx >= sentinel {
                NO_OBSTACLE
            } else {
                dx.min(f64::from(SATURATED)) as u32
            };
        }
    }
    out
}

/// Scratch space for the 1-D lower envelope of parabolas `(q - p)^2 + f(p)`.
struct Envelope {
    /// The apexes `p` of the parabolas in the envelope, left to right.
    apex: Vec<usize>,
    /// `bound[i]..bound[i + 1]` is where parabola `apex[i]` is the lowest.
    bound: Vec<f64>,
}

impl Envelope {
    fn with_capacity(n: usize) -> Self {
        Self {
            apex: vec![0; n],
            bound: vec![0.0; n + 1],
        }
    }

    /// `d[q] = min over p of (q - p)^2 + f[p]`.
    fn transform(&mut self, f: &[f64], d: &mut [f64]) {
        let n = f.len();
        let (apex, bound) = (&mut self.apex, &mut self.bound);
        let mut k = 0;
        apex[0] = 0;
        bound[0] = f64::NEG_INFINITY;
        bound[1] = f64::INFINITY;
        for q in 1..n {
            let qf = q as f64;
            let lifted_q = f[q] + qf * qf;
            loop {
                let p = apex[k];
                let pf = p as f64;
                // Where the parabola from q overtakes the one from p.
                let s = (lifted_q - (f[p] + pf * pf)) / (2.0 * (qf - pf));
                if k > 0 && s <= bound[k] {
                    k -= 1;
                } else {
                    k += 1;
                    apex[k] = q;
                    bound[k] = s;
                    bound[k + 1] = f64::INFINITY;
                    break;
                }
            }
        }
        k = 0;
        for (q, dq) in d.iter_mut().enumerate().take(n) {
            let qf = q as f64;
            while bound[k + 1] < qf {
                k += 1;
            }
            let p = apex[k];
            *dq = (qf - p as f64).powi(2) + f[p];
        }
    }
}
