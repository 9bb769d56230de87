//! The global map: a `terrain::GridMap` in a fixed world frame, into which every robot's local
//! maps are fused (method.md 4), plus the two layers the base station owns:
//!
//! - `override`: the operator's verdicts (1 traversable, 0 impassable, NaN none). It wins over
//!   every registration, past and future.
//! - `planning`: what the planner reads, per cell: the override if set; else Algorithm 1's first
//!   branch from the fused collapsibility where a probe spoke (`T = 1 - C`, 0 if `C > C_max`),
//!   but never above the score vision gives the cell's class (a probe that holds says the robot
//!   may step there, not that the ground is better than it looks: otherwise the planner bends its
//!   path toward every probed spot and each bend needs probes of its own); else the fused
//!   traversability; NaN where nothing is known.
//! - `preferred` (not a layer of the file; recomputed from the others): the planning score, but
//!   0 on unprobed ground of a questionable class that a probe of the same class found collapsing
//!   within `map.likely_collapse_radius_m` (and nearer than any probe of the class that held).
//!   The planner plans on it first and on `planning` only when it finds no path (planning.rs).
//!   A probe speaks for what it touched (the robot's feet and the shield go by touched ground
//!   alone); for choosing a way, a river found deep at one point is likely deep a metre on, and
//!   without this the planner tried every metre of it.
//!
//! Invariant: the map never moves, so its storage is in logical row-major order and a cell's
//! storage offset is `y * width + x`.

use std::collections::VecDeque;

use protocol::LocalMap;
use protocol::mapfile::MapFile;
use terrain::grid_map::{Geometry, GridMap, GridMapError, Index, Position};
use terrain::planner::{NO_OBSTACLE, squared_distance_transform};
use terrain::registration::{LayerFusion, RegistrationStats, register};
use terrain::semantics::{PLANTS, WATER};
use terrain::traversability::{COLLAPSIBILITY, TRAVERSABILITY};

use crate::config::MapConfig;

pub const OVERRIDE: &str = "override";
pub const PLANNING: &str = "planning";

pub use terrain::grid_map::CellRect;

/// Why a local map was refused. Nothing of the map is fused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MapRefused {
    #[error("resolution {local} m differs from the global map's {global} m")]
    Resolution { local: f64, global: f64 },
    #[error("origin ({x}, {y}) m is not on the {resolution} m lattice")]
    OffLattice { x: f64, y: f64, resolution: f64 },
    #[error("{width} x {height} cells is larger than the {max} cells allowed")]
    TooLarge { width: u32, height: u32, max: usize },
    #[error("lies entirely outside the global map")]
    Outside,
    #[error(transparent)]
    Map(#[from] GridMapError),
    #[error(transparent)]
    Registration(#[from] terrain::registration::RegistrationError),
}

/// What one registration did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Registered {
    pub stats: RegistrationStats,
    /// The cells of the global map the local map covered.
    pub rect: CellRect,
    /// Cells whose planning score changed by more than the threshold (or became known).
    pub planning_changed: usize,
}

pub struct GlobalMap {
    map: GridMap,
    fusion: Vec<LayerFusion>,
    max_collapsibility: f32,
    change_threshold: f32,
    max_local_cells: usize,
    /// Bumped by every change (registration or override); the console's `map.seq`.
    seq: u64,
    /// The cells anything is known of (registrations and overrides).
    known: CellRect,
    /// Per cell, the `seq` at which its planning score last changed: lets a planner ask "did
    /// anything change near my path since seq N" in time proportional to the path.
    changed_at: Vec<u64>,
    /// Bumped when the map is replaced wholesale (`load`).
    generation: u64,
    /// The latest rectangles whose planning scores were rewritten, `(seq, cells)`, oldest first:
    /// every rewrite after `rewrites_from` is here, so that a planner can update what it
    /// prepared rather than prepare it anew.
    rewrites: VecDeque<(u64, CellRect)>,
    rewrites_from: u64,
    prior: Option<SemanticPrior>,
    /// The preferred planning scores, row-major (see the module documentation).
    preferred: Vec<f32>,
    /// `map.likely_collapse_radius_m` in cells.
    likely_radius_cells: f64,
}

/// The scores vision gives the questionable classes (Algorithm 1), which caps a probed cell's
/// planning score.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SemanticPrior {
    pub plants_score: f32,
    pub water_score: f32,
    pub known_probability: f32,
}

impl SemanticPrior {
    pub fn from_config(config: &terrain::config::TerrainConfig) -> SemanticPrior {
        SemanticPrior {
            plants_score: config.traversability.plants_score as f32,
            water_score: config.traversability.water_score as f32,
            known_probability: config.semantics.known_probability,
        }
    }

    /// The score of a cell with this plants and water evidence (1: no questionable class).
    fn score(&self, plants: f32, water: f32) -> f32 {
        let mut s = 1.0f32;
        if plants >= self.known_probability {
            s = s.min(self.plants_score);
        }
        if water >= self.known_probability {
            s = s.min(self.water_score);
        }
        s
    }
}

/// How many planning-layer rewrites a map remembers (`GlobalMap::rewritten_since`).
const REWRITE_LOG: usize = 64;

impl GlobalMap {
    pub fn new(
        config: &MapConfig,
        fusion: Vec<LayerFusion>,
        max_collapsibility: f64,
    ) -> Result<Self, GridMapError> {
        let r = config.resolution_m;
        let width = (config.size_m[0] / r).round() as usize;
        let height = (config.size_m[1] / r).round() as usize;
        let geometry = Geometry::new(
            r,
            width,
            height,
            Position::new(config.origin_m[0], config.origin_m[1]),
        )?;
        let mut names: Vec<String> = Vec::new();
        for spec in &fusion {
            names.push(spec.layer.clone());
            names.push(spec.global_variance_layer());
        }
        names.push(OVERRIDE.to_owned());
        names.push(PLANNING.to_owned());
        let refs: Vec<&str> = names.iter().map(String::as_str).collect();
        let map = GridMap::new(geometry, &refs)?;
        Ok(Self {
            changed_at: vec![0; map.geometry().len()],
            preferred: vec![f32::NAN; map.geometry().len()],
            likely_radius_cells: config.likely_collapse_radius_m.max(0.0) / r,
            map,
            fusion,
            max_collapsibility: max_collapsibility as f32,
            change_threshold: config.change_threshold,
            max_local_cells: config.max_local_cells,
            seq: 0,
            known: CellRect::default(),
            generation: 0,
            rewrites: VecDeque::new(),
            rewrites_from: 0,
            prior: None,
        })
    }

    /// Caps probed cells' planning scores by their class's vision score (see the module
    /// documentation); without it, a probe that holds scores `1 - C`.
    pub fn set_semantic_prior(&mut self, prior: SemanticPrior) {
        self.prior = Some(prior);
        self.refresh_planning(self.known);
    }

    pub fn grid(&self) -> &GridMap {
        &self.map
    }

    pub fn geometry(&self) -> &Geometry {
        self.map.geometry()
    }

    pub fn seq(&self) -> u64 {
        self.seq
    }

    /// Which map this is: it changes when the map is replaced wholesale ([`GlobalMap::load`]).
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// The bounding rectangle of every planning score rewritten after `seq` (empty if none), or
    /// `None` if this map no longer remembers that far back or is another `generation`.
    pub fn rewritten_since(&self, generation: u64, seq: u64) -> Option<CellRect> {
        (generation == self.generation && seq >= self.rewrites_from && seq <= self.seq).then(|| {
            self.rewrites
                .iter()
                .filter(|&&(at, _)| at > seq)
                .fold(CellRect::default(), |all, &(_, rect)| all.union(rect))
        })
    }

    pub fn known_rect(&self) -> CellRect {
        self.known
    }

    /// The planning scores in row-major order (see the module invariant).
    pub fn planning(&self) -> &[f32] {
        let id = self.map.layer_id(PLANNING).expect("created in new");
        self.map.storage(id)
    }

    /// The preferred planning scores in row-major order: `planning`, with ground that nearby
    /// probes say is likely to collapse made impassable (see the module documentation).
    pub fn preferred(&self) -> &[f32] {
        &self.preferred
    }

    /// The `seq` at which each cell's planning or preferred score last changed, row-major.
    pub fn changed_at(&self) -> &[u64] {
        &self.changed_at
    }

    pub fn index_of(&self, p: Position) -> Option<Index> {
        self.map.geometry().index_of(p)
    }

    /// Fuses a local map. Refuses, touching nothing, a map of another resolution, off the
    /// lattice, too large, or entirely outside.
    pub fn register(&mut self, local: LocalMap) -> Result<Registered, MapRefused> {
        let g = *self.map.geometry();
        let r = g.resolution_m;
        if (local.resolution_m - r).abs() > 1e-9 * r {
            return Err(MapRefused::Resolution {
                local: local.resolution_m,
                global: r,
            });
        }
        let cells = local.width as usize * local.height as usize;
        if cells > self.max_local_cells {
            return Err(MapRefused::TooLarge {
                width: local.width,
                height: local.height,
                max: self.max_local_cells,
            });
        }
        let off = |v: f64| ((v / r) - (v / r).round()).abs() > 1e-3;
        if off(local.origin_x_m) || off(local.origin_y_m) {
            return Err(MapRefused::OffLattice {
                x: local.origin_x_m,
                y: local.origin_y_m,
                resolution: r,
            });
        }
        let lg = Geometry::new(
            r,
            local.width as usize,
            local.height as usize,
            Position::new(local.origin_x_m, local.origin_y_m),
        )
        .map_err(MapRefused::from)?;
        let rect = overlap(&g, &lg).ok_or(MapRefused::Outside)?;
        let layers = local
            .layers
            .into_iter()
            .map(|l| (l.name, l.values))
            .collect();
        let local_map = GridMap::from_row_major(lg, layers).map_err(MapRefused::from)?;
        let stats = register(
            &mut self.map,
            &local_map,
            &self.fusion,
            self.change_threshold,
        )
        .map_err(MapRefused::from)?;
        self.seq += 1;
        self.known = self.known.union(rect);
        let planning_changed = self.refresh_planning(rect);
        Ok(Registered {
            stats,
            rect,
            planning_changed,
        })
    }

    /// Sets the operator's verdict (`Some(T)`) on the cells whose centres lie inside `outline`
    /// (a polygon, if it has three vertices or more) or else inside the box `min..max`. Returns
    /// the cells touched and how many there were.
    pub fn set_override(
        &mut self,
        outline: &[[f64; 2]],
        min: Position,
        max: Position,
        value: f32,
    ) -> (CellRect, usize) {
        let g = *self.map.geometry();
        let Some(rect) = rect_of(&g, min, max) else {
            return (CellRect::default(), 0);
        };
        let id = self.map.layer_id(OVERRIDE).expect("created in new");
        let mut count = 0;
        for y in rect.y0..rect.y0 + rect.height {
            for x in rect.x0..rect.x0 + rect.width {
                let p = g.position_of(Index::new(x, y));
                if outline.len() >= 3 && !inside_polygon(outline, p) {
                    continue;
                }
                self.map.set(id, Index::new(x, y), value);
                count += 1;
            }
        }
        self.seq += 1;
        self.known = self.known.union(rect);
        self.refresh_planning(rect);
        (rect, count)
    }

    /// Every layer, with the geometry, as a map file (`extra` goes into its metadata, with the
    /// map's `seq`).
    pub fn to_mapfile(&self, mut extra: serde_json::Map<String, serde_json::Value>) -> MapFile {
        let g = self.map.geometry();
        let o = g.origin();
        extra.insert("seq".into(), self.seq.into());
        extra.insert(
            "known".into(),
            serde_json::to_value(self.known).unwrap_or_default(),
        );
        MapFile {
            resolution_m: g.resolution_m,
            width: g.width,
            height: g.height,
            origin_x_m: o.x,
            origin_y_m: o.y,
            layers: self
                .map
                .layer_names()
                .map(|name| {
                    let id = self.map.layer_id(name).expect("listed");
                    (name.to_owned(), self.map.storage(id).to_vec())
                })
                .collect(),
            extra,
        }
    }

    /// Takes over a saved map: the file's geometry replaces this one's, every layer both have is
    /// copied, and the planning layer is recomputed from them (with this map's `C_max`). Layers
    /// of the file that this map does not fuse are ignored; their names are returned. The `seq`
    /// continues from the file's.
    pub fn load(&mut self, file: &MapFile) -> Result<Vec<String>, MapRefused> {
        let geometry = Geometry::new(
            file.resolution_m,
            file.width,
            file.height,
            Position::new(file.origin_x_m, file.origin_y_m),
        )
        .map_err(MapRefused::from)?;
        let names: Vec<String> = self.map.layer_names().map(str::to_owned).collect();
        let refs: Vec<&str> = names.iter().map(String::as_str).collect();
        let mut map = GridMap::new(geometry, &refs).map_err(MapRefused::from)?;
        let mut ignored = Vec::new();
        let mut known: Option<(usize, usize, usize, usize)> = None;
        for (name, values) in &file.layers {
            let Some(id) = map.layer_id(name).filter(|_| name != PLANNING) else {
                if name != PLANNING {
                    ignored.push(name.clone());
                }
                continue;
            };
            map.storage_mut(id).copy_from_slice(values);
            for (i, v) in values.iter().enumerate() {
                if !v.is_nan() {
                    let (x, y) = (i % file.width, i / file.width);
                    let k = known.get_or_insert((x, y, x, y));
                    *k = (k.0.min(x), k.1.min(y), k.2.max(x), k.3.max(y));
                }
            }
        }
        self.map = map;
        self.changed_at = vec![0; geometry.len()];
        self.preferred = vec![f32::NAN; geometry.len()];
        self.seq = file
            .extra
            .get("seq")
            .and_then(serde_json::Value::as_u64)
            .unwrap_or(0);
        self.known = known.map_or(CellRect::default(), |(x0, y0, x1, y1)| CellRect {
            x0,
            y0,
            width: x1 - x0 + 1,
            height: y1 - y0 + 1,
        });
        self.generation += 1;
        self.rewrites.clear();
        self.rewrites_from = self.seq;
        self.refresh_planning(self.known);
        Ok(ignored)
    }

    /// Recomputes the planning scores over `rect`, and the preferred ones over what they depend
    /// on (`rect` grown by the likely-collapse radius); returns how many of either changed.
    fn refresh_planning(&mut self, rect: CellRect) -> usize {
        let width = self.map.width();
        let wide = rect.grown(
            self.likely_radius_cells.ceil() as usize,
            width,
            self.map.height(),
        );
        let (Some(plan_id), Some(ov_id)) =
            (self.map.layer_id(PLANNING), self.map.layer_id(OVERRIDE))
        else {
            return 0;
        };
        let c_id = self.map.layer_id(COLLAPSIBILITY);
        let t_id = self.map.layer_id(TRAVERSABILITY);
        let (p_id, w_id) = (self.map.layer_id(PLANTS), self.map.layer_id(WATER));
        let prior = self.prior;
        let (cmax, threshold, seq) = (self.max_collapsibility, self.change_threshold, self.seq);
        if self.rewrites.len() == REWRITE_LOG
            && let Some((dropped, _)) = self.rewrites.pop_front()
        {
            self.rewrites_from = dropped;
        }
        self.rewrites.push_back((seq, wide));
        let mut changed = 0;
        let mut row = vec![f32::NAN; rect.width];
        for y in rect.y0..rect.y0 + rect.height {
            let base = y * width + rect.x0;
            {
                let ov = &self.map.storage(ov_id)[base..base + rect.width];
                let c = c_id.map(|l| &self.map.storage(l)[base..base + rect.width]);
                let t = t_id.map(|l| &self.map.storage(l)[base..base + rect.width]);
                let pl = p_id.map(|l| &self.map.storage(l)[base..base + rect.width]);
                let wa = w_id.map(|l| &self.map.storage(l)[base..base + rect.width]);
                for (k, out) in row.iter_mut().enumerate() {
                    let read = |layer: Option<&[f32]>| layer.map_or(f32::NAN, |v| v[k]);
                    let cap = prior.map_or(1.0, |p| p.score(read(pl), read(wa)));
                    *out = planning_score(ov[k], read(c), read(t), cmax, cap);
                }
            }
            let plan = &mut self.map.storage_mut(plan_id)[base..base + rect.width];
            for (k, (&new, old)) in row.iter().zip(plan.iter_mut()).enumerate() {
                if score_moved(*old, new, threshold) {
                    changed += 1;
                    self.changed_at[base + k] = seq;
                }
                *old = new;
            }
        }
        changed + self.refresh_preferred(wide)
    }

    /// Recomputes the preferred scores over `rect` from the planning scores and the probes
    /// within the likely-collapse radius of it; returns how many changed.
    fn refresh_preferred(&mut self, rect: CellRect) -> usize {
        let width = self.map.width();
        let likely = match self.prior {
            Some(prior) if self.likely_radius_cells > 0.0 => {
                let window = rect.grown(
                    self.likely_radius_cells.ceil() as usize,
                    width,
                    self.map.height(),
                );
                self.likely_collapsing(window, prior).map(|l| (window, l))
            }
            _ => None,
        };
        let plan_id = self.map.layer_id(PLANNING).expect("created in new");
        let (threshold, seq) = (self.change_threshold, self.seq);
        let mut changed = 0;
        for y in rect.y0..rect.y1() {
            for x in rect.x0..rect.x1() {
                let k = y * width + x;
                let planning = self.map.storage(plan_id)[k];
                let avoided = likely
                    .as_ref()
                    .is_some_and(|(w, l)| l[(y - w.y0) * w.width + (x - w.x0)]);
                let new = if avoided { 0.0 } else { planning };
                if score_moved(self.preferred[k], new, threshold) {
                    changed += 1;
                    self.changed_at[k] = seq;
                }
                self.preferred[k] = new;
            }
        }
        changed
    }

    /// Per cell of `window` (row-major within it): unprobed ground of a questionable class
    /// (without an override) that a probed cell of the same class found collapsing (`C > C_max`)
    /// lies within the likely-collapse radius of, nearer than any probed cell of that class that
    /// held. `None` when no probe in the window collapsed.
    fn likely_collapsing(&self, window: CellRect, prior: SemanticPrior) -> Option<Vec<bool>> {
        let width = self.map.width();
        let n = window.width * window.height;
        let read = |name: &str| self.map.layer_id(name).map(|id| self.map.storage(id));
        let (Some(c), Some(ov)) = (read(COLLAPSIBILITY), read(OVERRIDE)) else {
            return None;
        };
        let (plants, water) = (read(PLANTS), read(WATER));
        let cmax = self.max_collapsibility;
        // Per questionable class (plants, water): probed cells that collapsed, that held, and
        // the unprobed cells of the class.
        let mut collapsed = [vec![false; n], vec![false; n]];
        let mut held = [vec![false; n], vec![false; n]];
        let mut unprobed = [vec![false; n], vec![false; n]];
        let mut any = [false; 2];
        for y in 0..window.height {
            for x in 0..window.width {
                let (i, k) = (
                    y * window.width + x,
                    (y + window.y0) * width + x + window.x0,
                );
                if !ov[k].is_nan() {
                    continue;
                }
                let evidence =
                    |layer: Option<&[f32]>| layer.is_some_and(|l| l[k] >= prior.known_probability);
                for (class, of_class) in [evidence(plants), evidence(water)].into_iter().enumerate()
                {
                    if !of_class {
                        continue;
                    }
                    if c[k].is_nan() {
                        unprobed[class][i] = true;
                    } else if c[k] > cmax {
                        collapsed[class][i] = true;
                        any[class] = true;
                    } else {
                        held[class][i] = true;
                    }
                }
            }
        }
        if !any.iter().any(|&a| a) {
            return None;
        }
        let limit = self.likely_radius_cells * self.likely_radius_cells * (1.0 + 1e-9);
        let mut out = vec![false; n];
        for class in 0..2 {
            if !any[class] {
                continue;
            }
            let to_collapsed =
                squared_distance_transform(window.width, window.height, &collapsed[class]);
            let to_held = squared_distance_transform(window.width, window.height, &held[class]);
            for i in 0..n {
                let d = to_collapsed[i];
                if unprobed[class][i] && d != NO_OBSTACLE && f64::from(d) <= limit && d < to_held[i]
                {
                    out[i] = true;
                }
            }
        }
        Some(out)
    }
}

/// A score changed for replanning: became known or unknown, or moved by more than `threshold`.
fn score_moved(old: f32, new: f32, threshold: f32) -> bool {
    if old.is_nan() || new.is_nan() {
        old.is_nan() != new.is_nan()
    } else {
        (new - old).abs() > threshold
    }
}

/// The score the planner reads for one cell (see the module documentation); `cap` is the
/// vision score of the cell's class (1 without one).
pub fn planning_score(
    override_t: f32,
    collapsibility: f32,
    traversability: f32,
    cmax: f32,
    cap: f32,
) -> f32 {
    if !override_t.is_nan() {
        override_t
    } else if !collapsibility.is_nan() {
        if collapsibility > cmax {
            0.0
        } else {
            (1.0 - collapsibility.clamp(0.0, 1.0)).min(cap)
        }
    } else {
        traversability
    }
}

/// The cells of `global` that `local` covers.
fn overlap(global: &Geometry, local: &Geometry) -> Option<CellRect> {
    let x0 = (local.origin_cell[0] - global.origin_cell[0]).max(0);
    let y0 = (local.origin_cell[1] - global.origin_cell[1]).max(0);
    let x1 = (local.origin_cell[0] + local.width as i64 - global.origin_cell[0])
        .min(global.width as i64);
    let y1 = (local.origin_cell[1] + local.height as i64 - global.origin_cell[1])
        .min(global.height as i64);
    (x1 > x0 && y1 > y0).then(|| CellRect {
        x0: x0 as usize,
        y0: y0 as usize,
        width: (x1 - x0) as usize,
        height: (y1 - y0) as usize,
    })
}

/// The cells whose centres lie in the box `a..b`, clipped to the map.
fn rect_of(g: &Geometry, a: Position, b: Position) -> Option<CellRect> {
    let mut it = g.rect_indices(a, b);
    let first = it.next()?;
    let last = it.last().unwrap_or(first);
    Some(CellRect {
        x0: first.x,
        y0: first.y,
        width: last.x - first.x + 1,
        height: last.y - first.y + 1,
    })
}

/// Even-odd rule.
fn inside_polygon(polygon: &[[f64; 2]], p: Position) -> bool {
    let mut inside = false;
    let mut j = polygon.len() - 1;
    for i in 0..polygon.len() {
        let ([xi, yi], [xj, yj]) = (polygon[i], polygon[j]);
        if (yi > p.y) != (yj > p.y) && p.x < (xj - xi) * (p.y - yi) / (yj - yi) + xi {
            inside = !inside;
        }
        j = i;
    }
    inside
}
