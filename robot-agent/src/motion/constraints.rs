//! The hard constraints of the robot's motion, in one grid over the local map: the cells no part
//! of the body may touch, and why. The local planner and the safety shield read the same
//! [`ConstraintMap`], built once per map refresh, so that what one plans the other passes.
//!
//! A cell is *hard* when any of these holds (method.md 6, design-autonomy.md):
//! - its traversability is at or below the impassable threshold (geometry, a probe that read
//!   soft or nothing, a denial, an operator's "impassable");
//! - (probing) it belongs to a questionable region that no probe has spoken for, or lies within
//!   the hazard margin of one or of ground a probe showed collapsing;
//! - it lies in an operator's keep-out zone, or outside the world's boundary (the fence);
//! - (if so configured) nothing is known of it: the camera has never seen it.
//!
//! Cells outside the local map count as hard too: the robot knows nothing there.

use hardware::{Body, OrientedBox, Pose2};
use serde::{Deserialize, Serialize};
use terrain::grid_map::{Geometry, GridMap, Index, Position};
use terrain::planner::{NO_OBSTACLE, squared_distance_transform};
use terrain::traversability::{COLLAPSIBILITY, TRAVERSABILITY};

use crate::probing::{Ground, ProbingMap};

/// Why a cell is hard; a cell can have several reasons (bit flags).
pub mod reason {
    pub const IMPASSABLE: u8 = 1;
    pub const UNPROBED: u8 = 2;
    pub const KEEP_OUT: u8 = 4;
    pub const OUTSIDE_WORLD: u8 = 8;
    pub const UNKNOWN: u8 = 16;
    /// Within the hazard margin of questionable or collapsing ground (its semantic border is
    /// known to a cell or two only).
    pub const NEAR_HAZARD: u8 = 32;
    /// Unprobed ground within a probe's overhang radius of a touch that held
    /// (`ProbingConfig::overhang_radius_m`): the body may reach over it, a foot may not stand
    /// on it.
    pub const FOOTHOLD: u8 = 64;
    /// The reasons that keep the whole body off a cell (all but [`FOOTHOLD`]); a foot keeps off
    /// a cell with any reason.
    pub const BOX: u8 = !FOOTHOLD;

    /// The reasons, for people.
    pub fn describe(flags: u8) -> String {
        let names = [
            (IMPASSABLE, "impassable ground"),
            (UNPROBED, "unprobed questionable ground"),
            (KEEP_OUT, "a keep-out zone"),
            (OUTSIDE_WORLD, "outside the world"),
            (UNKNOWN, "unknown ground"),
            (
                NEAR_HAZARD,
                "the margin of questionable or collapsing ground",
            ),
            (FOOTHOLD, "unprobed ground beside a probe, for no foot"),
        ];
        let parts: Vec<&str> = names
            .iter()
            .filter(|(f, _)| flags & f != 0)
            .map(|(_, n)| *n)
            .collect();
        if parts.is_empty() {
            "nothing".into()
        } else {
            parts.join(" and ")
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ConstraintConfig {
    /// Cells at or below this traversability are impassable (the planner's threshold).
    pub impassable_threshold: f64,
    /// Cells the camera has never seen are hard. Off (the default), they are walked at
    /// `unknown_score`, dear enough that plans keep to seen ground where they can: the camera
    /// looks ahead, so that turning or backing up sweeps ground beside and behind the robot that
    /// it may not have seen, and the shadow behind every patch and boulder stays unknown until
    /// the robot rounds it. Every hazard the simulator knows is visible (water and plants by
    /// colour, obstacles by shape), and questionable ground is hard until probed anyway.
    pub unknown_is_hard: bool,
    /// The traversability score of an unknown cell when unknown cells are not hard.
    pub unknown_score: f64,
    /// The cost of entering a cell is `1 + cost_k * (1 - T)` per metre (the planner's `k`).
    pub cost_k: f64,
    /// Cells within this of unprobed questionable ground, or of ground a probe (or a denial)
    /// showed collapsing, are hard too: vision places a patch's border within a cell or two.
    pub hazard_margin_m: f64,
    /// `C_max`: collapsibility above this is collapsing ground (the agent sets it from the
    /// terrain configuration).
    #[serde(skip)]
    pub max_collapsibility: f64,
}

impl Default for ConstraintConfig {
    fn default() -> Self {
        Self {
            impassable_threshold: 0.05,
            unknown_is_hard: false,
            unknown_score: 0.3,
            cost_k: 3.0,
            hazard_margin_m: 0.1,
            max_collapsibility: 0.5,
        }
    }
}

/// Where the robot may go at all: inside the world's boundary, outside every keep-out zone.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Fence {
    /// `[min, max]` corners of the world, if known.
    pub keep_in: Option<[[f64; 2]; 2]>,
    /// Simple polygons, world metres.
    pub keep_out: Vec<Vec<[f64; 2]>>,
}

/// One hard cell the body touches: its world lattice cell and its reasons.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Touch {
    pub cell: [i64; 2],
    pub reasons: u8,
}

/// The hard constraints over the local map (logical row-major, as the map's geometry).
#[derive(Clone, Debug)]
pub struct ConstraintMap {
    geometry: Geometry,
    flags: Vec<u8>,
    /// Per cell: the cost factor of walking over it, `1 + k (1 - T)`; infinite where hard.
    factor: Vec<f32>,
    /// Per cell: the squared distance, in cells², from its centre to the nearest hard cell's.
    clearance_sq: Vec<u32>,
    hard_cells: usize,
    scratch: Vec<bool>,
    /// Scratch per rebuild: cells the body may overhang (near a touch that held).
    overhang: Vec<bool>,
    /// Scratch per rebuild: cells a verdict covers.
    covered: Vec<bool>,
}

impl ConstraintMap {
    /// An empty map (everything hard) of the given geometry.
    pub fn new(geometry: Geometry) -> ConstraintMap {
        let n = geometry.width * geometry.height;
        ConstraintMap {
            geometry,
            flags: vec![reason::UNKNOWN; n],
            factor: vec![f32::INFINITY; n],
            clearance_sq: vec![0; n],
            hard_cells: n,
            scratch: Vec::new(),
            overhang: Vec::new(),
            covered: Vec::new(),
        }
    }

    /// Builds the constraints of `map` (its traversability layer), the unprobed regions of
    /// `probing` (None: vision only, questionable ground is walked like any other) and the fence.
    pub fn build(
        map: &GridMap,
        probing: Option<&ProbingMap>,
        fence: &Fence,
        config: &ConstraintConfig,
    ) -> ConstraintMap {
        let mut out = ConstraintMap::new(*map.geometry());
        out.rebuild(map, probing, fence, config);
        out
    }

    /// [`ConstraintMap::build`] into this map's buffers.
    pub fn rebuild(
        &mut self,
        map: &GridMap,
        probing: Option<&ProbingMap>,
        fence: &Fence,
        config: &ConstraintConfig,
    ) {
        self.rebuild_with(map, probing, fence, config, None);
    }

    /// [`ConstraintMap::rebuild`], but with unprobed questionable ground walkable at `dear`
    /// extra cost per metre (and no hazard margin around it): the map of "where would the robot
    /// go if that ground held", from which the probing planner learns what to probe.
    pub fn rebuild_relaxed(
        &mut self,
        map: &GridMap,
        probing: &ProbingMap,
        fence: &Fence,
        config: &ConstraintConfig,
        dear: f32,
    ) {
        self.rebuild_with(map, Some(probing), fence, config, Some(dear));
    }

    fn rebuild_with(
        &mut self,
        map: &GridMap,
        probing: Option<&ProbingMap>,
        fence: &Fence,
        config: &ConstraintConfig,
        relaxed: Option<f32>,
    ) {
        let g = *map.geometry();
        let n = g.width * g.height;
        self.geometry = g;
        self.flags.clear();
        self.flags.resize(n, 0);
        self.factor.clear();
        self.factor.resize(n, 1.0);
        let t_layer = map.layer_id(TRAVERSABILITY);
        let c_layer = map.layer_id(COLLAPSIBILITY);
        let threshold = config.impassable_threshold as f32;
        let c_max = config.max_collapsibility as f32;
        let k = config.cost_k as f32;
        self.scratch.clear();
        self.scratch.resize(n, false);
        // Where the body may overhang unprobed ground: near a touch that held.
        let mut overhang = std::mem::take(&mut self.overhang);
        overhang.clear();
        overhang.resize(n, false);
        if let (Some(p), None) = (probing, relaxed) {
            let r = p.config().overhang_radius_m;
            for spot in p.holding_spots(config.max_collapsibility) {
                for index in g.circle_indices(spot, r) {
                    overhang[g.linear(index)] = true;
                }
            }
        }
        for y in 0..g.height {
            for x in 0..g.width {
                let index = Index::new(x, y);
                let i = y * g.width + x;
                let t = t_layer
                    .and_then(|id| map.get(id, index))
                    .unwrap_or(f32::NAN);
                let mut flags = 0;
                let score = if t.is_nan() {
                    if config.unknown_is_hard {
                        flags |= reason::UNKNOWN;
                    }
                    config.unknown_score as f32
                } else {
                    if t <= threshold {
                        flags |= reason::IMPASSABLE;
                    }
                    t.clamp(0.0, 1.0)
                };
                let mut dear = 0.0;
                match (probing.map(|p| p.ground_at(index)), relaxed) {
                    (Some(Ground::Unprobed), None) if overhang[i] => flags |= reason::FOOTHOLD,
                    (Some(Ground::Unprobed), None) => {
                        flags |= reason::UNPROBED;
                        self.scratch[i] = true;
                    }
                    // Ground the robot gave up probing stays hard on the relaxed map too:
                    // asking again where it would go if that ground held finds it again.
                    (Some(Ground::Unprobed), Some(_))
                        if probing.is_some_and(|p| p.given_up_near(g.position_of(index))) =>
                    {
                        flags |= reason::UNPROBED;
                        self.scratch[i] = true;
                    }
                    (Some(Ground::Unprobed), Some(extra)) => dear = extra,
                    _ => {}
                }
                if c_layer
                    .and_then(|id| map.get(id, index))
                    .is_some_and(|c| c > c_max)
                {
                    self.scratch[i] = true;
                }
                let p = g.position_of(index);
                if let Some([lo, hi]) = fence.keep_in {
                    let h = g.resolution_m / 2.0;
                    let inside = p.x - h >= lo[0] - 1e-9
                        && p.y - h >= lo[1] - 1e-9
                        && p.x + h <= hi[0] + 1e-9
                        && p.y + h <= hi[1] + 1e-9;
                    if !inside {
                        flags |= reason::OUTSIDE_WORLD;
                    }
                }
                if fence
                    .keep_out
                    .iter()
                    .any(|poly| inside_polygon(poly, [p.x, p.y]))
                {
                    flags |= reason::KEEP_OUT;
                }
                self.flags[i] = flags;
                self.factor[i] = if flags & reason::BOX != 0 {
                    f32::INFINITY
                } else {
                    1.0 + k * (1.0 - score) + dear
                };
            }
        }
        // The hazard margin: every cell within it of a hazard cell (marked above) is hard,
        // unless a verdict covers it.
        self.overhang = overhang;
        let mut covered = std::mem::take(&mut self.covered);
        covered.clear();
        match c_layer {
            Some(id) => covered.extend((0..n).map(|i| {
                map.get(id, Index::new(i % g.width, i / g.width))
                    .is_some_and(|c| c.is_finite())
            })),
            None => covered.resize(n, false),
        }
        let r = (config.hazard_margin_m / g.resolution_m).floor() as i64;
        if r > 0 {
            let r2 = r * r;
            let (w, h) = (g.width as i64, g.height as i64);
            for i in 0..n {
                if !self.scratch[i] {
                    continue;
                }
                let (x, y) = ((i % g.width) as i64, (i / g.width) as i64);
                for dy in -r..=r {
                    for dx in -r..=r {
                        let (nx, ny) = (x + dx, y + dy);
                        if dx * dx + dy * dy > r2 || nx < 0 || ny < 0 || nx >= w || ny >= h {
                            continue;
                        }
                        let j = (ny * w + nx) as usize;
                        // Ground a verdict covers is not grown into: its edge is where the
                        // verdict's radius ends, known exactly, not a border vision placed.
                        // Nor is the overhang ring: its edge is the overhang radius.
                        if self.flags[j] == 0 && !covered[j] {
                            self.flags[j] |= reason::NEAR_HAZARD;
                            self.factor[j] = f32::INFINITY;
                        }
                    }
                }
            }
        }
        self.covered = covered;
        self.scratch.clear();
        self.scratch
            .extend(self.flags.iter().map(|&f| f & reason::BOX != 0));
        self.hard_cells = self.scratch.iter().filter(|&&h| h).count();
        self.clearance_sq = squared_distance_transform(g.width, g.height, &self.scratch);
    }

    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    pub fn hard_cells(&self) -> usize {
        self.hard_cells
    }

    fn cell_of(&self, x_m: f64, y_m: f64) -> Option<usize> {
        let index = self.geometry.index_of(Position::new(x_m, y_m))?;
        Some(self.geometry.linear(index))
    }

    /// The reasons cell `index` is hard (0: free); see [`reason::BOX`] for the body's.
    pub fn flags(&self, index: Index) -> u8 {
        if !self.geometry.contains_index(index) {
            return reason::UNKNOWN;
        }
        self.flags[self.geometry.linear(index)]
    }

    /// The reasons the cell at a world point is hard (outside the map: unknown).
    pub fn flags_at(&self, x_m: f64, y_m: f64) -> u8 {
        self.cell_of(x_m, y_m)
            .map_or(reason::UNKNOWN, |i| self.flags[i])
    }

    /// The cost factor at a world point (infinite where hard or off the map).
    pub fn factor_at(&self, x_m: f64, y_m: f64) -> f32 {
        self.cell_of(x_m, y_m)
            .map_or(f32::INFINITY, |i| self.factor[i])
    }

    /// The cost factor of cell `i` (logical row-major).
    pub fn factor(&self, i: usize) -> f32 {
        self.factor[i]
    }

    /// The distance from the centre of the cell at a world point to the nearest hard cell's
    /// centre (0 off the map).
    pub fn clearance_at(&self, x_m: f64, y_m: f64) -> f64 {
        self.cell_of(x_m, y_m).map_or(0.0, |i| self.clearance_m(i))
    }

    /// The clearance of cell `i` (logical row-major), metres.
    pub fn clearance_m(&self, i: usize) -> f64 {
        match self.clearance_sq[i] {
            NO_OBSTACLE => f64::INFINITY,
            d => f64::from(d).sqrt() * self.geometry.resolution_m,
        }
    }

    /// The cells within `half_m` of `centre` as a picture for people (a debug aid), top row
    /// first, one character a cell: `#` hard for the body, `f` for no foot, `.` free; `mark`
    /// may draw over a cell (given its lattice cell and its flags).
    pub fn picture(
        &self,
        centre: [f64; 2],
        half_m: f64,
        mark: impl Fn([i64; 2], u8) -> Option<char>,
    ) -> String {
        let res = self.geometry.resolution_m;
        let cell = |v: f64| (v / res).floor() as i64;
        let (x0, x1) = (cell(centre[0] - half_m), cell(centre[0] + half_m));
        let (y0, y1) = (cell(centre[1] - half_m), cell(centre[1] + half_m));
        let mut out = String::new();
        for y in (y0..=y1).rev() {
            for x in x0..=x1 {
                let flags = self
                    .geometry
                    .index_of_lattice([x, y])
                    .map_or(reason::UNKNOWN, |i| self.flags(i));
                let c = mark([x, y], flags).unwrap_or(if flags & reason::BOX != 0 {
                    '#'
                } else if flags != 0 {
                    'f'
                } else {
                    '.'
                });
                out.push(c);
            }
            out.push('\n');
        }
        out
    }

    /// Whether the box lies wholly on the map.
    pub fn on_map(&self, b: &OrientedBox) -> bool {
        let g = &self.geometry;
        let o = g.origin();
        let (w, h) = g.extent_m();
        b.corners()
            .iter()
            .all(|c| c[0] >= o.x && c[1] >= o.y && c[0] <= o.x + w && c[1] <= o.y + h)
    }

    /// Whether the box touches (overlaps) a hard cell, or leaves the map.
    pub fn box_touches_hard(&self, b: &OrientedBox) -> bool {
        if !self.on_map(b) {
            return true;
        }
        let Some(c) = self.cell_of(b.centre[0], b.centre[1]) else {
            return true;
        };
        if self.hard_cells == 0 {
            return false;
        }
        let res = self.geometry.resolution_m;
        let w = self.geometry.width;
        let centre = self.geometry.position_of(Index::new(c % w, c / w));
        let e = (b.centre[0] - centre.x).hypot(b.centre[1] - centre.y);
        let d = self.clearance_m(c);
        let circumscribed = b.half_length_m.hypot(b.half_width_m);
        // Every hard cell's centre is at least d - e from the box's centre; a square of side
        // `res` reaches `res / sqrt(2)` from its centre.
        if d - e > circumscribed + res * std::f64::consts::FRAC_1_SQRT_2 {
            return false;
        }
        // A hard cell's centre inside the box's inscribed disc lies inside the box.
        if d + e <= b.half_length_m.min(b.half_width_m) {
            return true;
        }
        let mut hit = false;
        self.for_each_cell_under(b, |_, flags| {
            hit |= flags & reason::BOX != 0;
            !hit
        });
        hit
    }

    /// The hard cells the box touches, appended to `out` (the box is assumed on the map; cells
    /// off it are not listed).
    pub fn box_touches(&self, b: &OrientedBox, out: &mut Vec<Touch>) {
        let g = self.geometry;
        self.for_each_cell_under(b, |index, flags| {
            if flags & reason::BOX != 0 {
                out.push(Touch {
                    cell: [
                        g.origin_cell[0] + index.x as i64,
                        g.origin_cell[1] + index.y as i64,
                    ],
                    reasons: flags,
                });
            }
            true
        });
    }

    /// Calls `f(index, flags)` for every map cell whose square the box overlaps, until `f`
    /// returns false.
    fn for_each_cell_under(&self, b: &OrientedBox, mut f: impl FnMut(Index, u8) -> bool) {
        let g = &self.geometry;
        let res = g.resolution_m;
        let corners = b.corners();
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for c in corners {
            for k in 0..2 {
                lo[k] = lo[k].min(c[k]);
                hi[k] = hi[k].max(c[k]);
            }
        }
        let o = g.origin();
        let col =
            |v: f64, o: f64, n: usize| ((v - o) / res).floor().clamp(0.0, n as f64 - 1.0) as usize;
        let (x0, x1) = (col(lo[0], o.x, g.width), col(hi[0], o.x, g.width));
        let (y0, y1) = (col(lo[1], o.y, g.height), col(hi[1], o.y, g.height));
        for y in y0..=y1 {
            for x in x0..=x1 {
                let index = Index::new(x, y);
                let i = y * g.width + x;
                let flags = self.flags[i];
                if flags & reason::BOX == 0 {
                    continue;
                }
                let p = g.position_of(index);
                if b.overlaps_square([p.x, p.y], res) && !f(index, flags) {
                    return;
                }
            }
        }
    }
}

/// How a motion is judged against the constraints, the same for the local planner and the
/// shield: the body's box, grown by `margin_m`, swept in steps of at most `step_m` of any body
/// point (grown by half a step more, so that nothing between two samples is missed).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sweep {
    pub margin_m: f64,
    pub step_m: f64,
}

impl Sweep {
    /// The box of `body` at `pose` as the sweep checks it.
    pub fn box_at(&self, body: &Body, pose: Pose2) -> OrientedBox {
        body.box_at(pose, self.margin_m + self.step_m / 2.0)
    }

    /// The poses along `cmd` held for `duration_s` from `start` (the start excluded, the end
    /// included), spaced so that no body point moves more than `step_m` between two.
    pub fn poses(
        &self,
        body: &Body,
        start: Pose2,
        cmd: hardware::VelocityCommand,
        duration_s: f64,
        out: &mut Vec<Pose2>,
    ) {
        let speed =
            cmd.forward_mps.abs() + cmd.yaw_rate_radps.abs() * body.circumscribed_radius_m();
        let travel = speed * duration_s.max(0.0);
        let n = (travel / self.step_m.max(1e-3)).ceil().max(1.0) as usize;
        let dt = duration_s.max(0.0) / n as f64;
        let mut pose = start;
        for _ in 0..n {
            pose = pose.advance(cmd, dt);
            out.push(pose);
        }
    }
}

/// Whether `p` lies inside the simple polygon `poly` (even-odd rule).
pub fn inside_polygon(poly: &[[f64; 2]], p: [f64; 2]) -> bool {
    let mut inside = false;
    let n = poly.len();
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + n - 1) % n]);
        if (a[1] > p[1]) != (b[1] > p[1]) {
            let x = a[0] + (p[1] - a[1]) / (b[1] - a[1]) * (b[0] - a[0]);
            if p[0] < x {
                inside = !inside;
            }
        }
    }
    inside
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A constraint map from an ASCII picture, top row first: `#` impassable, `?` unprobed,
    /// `.` free, `~` free and dear, `f` no foot (the box may reach over it), ` ` unknown. Cells of `resolution_m`, the lower-left corner at `origin`.
    pub fn from_ascii(picture: &str, resolution_m: f64, origin: Position) -> ConstraintMap {
        let rows: Vec<&str> = picture.lines().filter(|l| !l.is_empty()).collect();
        let (h, w) = (rows.len(), rows.iter().map(|r| r.len()).max().unwrap_or(0));
        let g = Geometry::new(resolution_m, w, h, origin).expect("geometry");
        let mut m = ConstraintMap::new(g);
        for (row, line) in rows.iter().enumerate() {
            let y = h - 1 - row;
            for x in 0..w {
                let c = line.as_bytes().get(x).copied().unwrap_or(b' ');
                let i = m.geometry.linear(Index::new(x, y));
                let (f, factor) = match c {
                    b'#' => (reason::IMPASSABLE, f32::INFINITY),
                    b'?' => (reason::UNPROBED, f32::INFINITY),
                    b'.' => (0, 1.0),
                    b'~' => (0, 2.5),
                    b'f' => (reason::FOOTHOLD, 1.0),
                    _ => (reason::UNKNOWN, f32::INFINITY),
                };
                m.flags[i] = f;
                m.factor[i] = factor;
            }
        }
        m.scratch = m.flags.iter().map(|&f| f & reason::BOX != 0).collect();
        m.hard_cells = m.scratch.iter().filter(|&&h| h).count();
        m.clearance_sq = squared_distance_transform(w, h, &m.scratch);
        m
    }

    /// A map of `w x h` free cells of 5 cm with hard cells where `hard(x, y)` (cell indices).
    pub fn free_map(w: usize, h: usize, hard: impl Fn(usize, usize) -> bool) -> ConstraintMap {
        let mut text = String::new();
        for row in 0..h {
            let y = h - 1 - row;
            for x in 0..w {
                text.push(if hard(x, y) { '#' } else { '.' });
            }
            text.push('\n');
        }
        from_ascii(&text, 0.05, Position::new(0.0, 0.0))
    }

    fn body() -> Body {
        Body::new(
            hardware::BaseLimits::default(),
            hardware::ArmGeometry::default(),
        )
    }

    #[test]
    fn the_fast_paths_agree_with_the_exact_check() {
        // A wall at x = 2.0 .. 2.05 m; boxes at many poses near it.
        let m = free_map(80, 60, |x, _| x == 40);
        let b = body();
        for k in 0..400 {
            let x = 1.3 + f64::from(k % 20) * 0.03;
            let heading = f64::from(k / 20) * 0.16;
            let bx = b.box_at(Pose2::new(x, 1.5, heading), 0.01);
            let mut exact = false;
            m.for_each_cell_under(&bx, |_, f| {
                exact |= f & reason::BOX != 0;
                true
            });
            assert_eq!(m.box_touches_hard(&bx), exact, "x {x} heading {heading}");
        }
    }

    #[test]
    fn the_fence_and_keep_outs_are_hard() {
        let g = Geometry::new(0.05, 40, 40, Position::new(-1.0, -1.0)).unwrap();
        let mut map = GridMap::new(g, &[TRAVERSABILITY]).unwrap();
        let t = map.layer_id(TRAVERSABILITY).unwrap();
        for y in 0..40 {
            for x in 0..40 {
                map.set(t, Index::new(x, y), 1.0);
            }
        }
        let fence = Fence {
            keep_in: Some([[0.0, 0.0], [10.0, 10.0]]),
            keep_out: vec![vec![[0.5, 0.5], [0.8, 0.5], [0.8, 0.8], [0.5, 0.8]]],
        };
        let m = ConstraintMap::build(&map, None, &fence, &ConstraintConfig::default());
        assert_eq!(m.flags_at(-0.02, 0.3), reason::OUTSIDE_WORLD);
        assert_eq!(m.flags_at(0.02, 0.3), 0);
        assert_eq!(m.flags_at(0.6, 0.6), reason::KEEP_OUT);
        assert_eq!(
            reason::describe(reason::KEEP_OUT | reason::UNPROBED),
            "unprobed questionable ground and a keep-out zone"
        );
    }
}
