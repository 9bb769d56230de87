//! The probing planner's map side (method.md 5): questionable regions in the local map, the
//! verdicts of past probes written back into it, and the choice of where to probe next.
//!
//! A probe speaks only for ground it touched: its verdict covers the cells of its class, connected
//! to its region, within `verdict_radius_m` of the spot it touched, nothing else. The record
//! keeps those cells on the world lattice, so the verdict survives the robot-centric map moving
//! away and back. As more of a patch comes into view, cells of the same class that touch a
//! record and lie within its radius join it. The rest of a patch needs probes of its own: depth
//! and soil vary inside ground that looks the same (a deep pool inside a shallow ford). Regions
//! are still split into tiles (`terrain::regions::tile_of`), so that the operator is asked
//! about pieces of ground of a bounded size.
//!
//! A sliver (a piece of questionable ground smaller than `sliver_area_m2`, typically the rim a
//! tile's or a radius's edge cuts off a patch) is not asked about on its own: it is judged with
//! the record of its class it touches, if that record's spot lies within `sliver_reach_m` of all
//! of it.

use std::collections::{HashSet, VecDeque};

use serde::{Deserialize, Serialize};
use terrain::config::TerrainConfig;
use terrain::grid_map::{GridMap, Index, Position};
use terrain::regions::{NEIGHBOURS_8, Region, RegionLabels, cluster, questionable_cells, tile_of};
use terrain::semantics::SemanticClass;
use terrain::traversability::COLLAPSIBILITY;

/// How far a verdict speaks, and what counts as a sliver.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProbingConfig {
    /// A verdict that the ground holds covers its region's cells within this of the spot the
    /// probe touched: a bet that the ground does not change within it, so it is small. A foot
    /// stands on questionable ground only where such a verdict covers it (or where a foot
    /// stood before).
    pub verdict_radius_m: f64,
    /// The body (not a foot) may reach over unprobed ground within this of a spot where a
    /// probe found ground that holds: the box overhangs the ring between `verdict_radius_m`
    /// and this, and its feet stand inside. A hidden edge (deep water beside a ford, the soft
    /// half of a patch) within this of a touch is harmless to the body; under a foot it is a
    /// fall. Spots given up on are avoided within this too.
    pub overhang_radius_m: f64,
    /// ... and no farther than this past the spot, as seen from where the robot stood to
    /// probe: ground beyond the stick is ground the stick did not touch.
    pub verdict_ahead_m: f64,
    /// A verdict that the ground does not hold covers this far (the cautious side: a wider
    /// verdict only makes the robot avoid more).
    pub soft_verdict_radius_m: f64,

    /// Unprobed ground of a class within this of a collapsing verdict of that class is
    /// suspect: it scores `soft_prior_score` (at most) for the planners, so that the way bends
    /// away from where ground was found collapsing and the probes go where ground is likelier to
    /// hold (it still needs a probe before a foot goes there).
    pub soft_prior_radius_m: f64,
    pub soft_prior_score: f32,
    /// Questionable pieces smaller than this are slivers (judged with a neighbouring verdict).
    pub sliver_area_m2: f64,
    /// A sliver is judged with a record that holds whose spot lies within this of every cell of
    /// it (with one that does not hold, within `soft_verdict_radius_m` plus this).
    pub sliver_reach_m: f64,

    /// Feet only between touches (0: off). When on, a verdict that holds speaks for the ground
    /// a foot may take only within `touch_radius_m` of its spot, and, within
    /// `verdict_radius_m`, inside a triangle (or on a segment) of touches of its class that
    /// held whose sides are at most this long: a hiker steps where the stick went and between
    /// such places, not beside them. A disc around one touch reaches across a hidden edge (the
    /// deep ditch beside a ford 2 cm from a touch on the ford's rim); ground enclosed by
    /// touches that held can hide an edge only where it curls in between them. The rest of the
    /// disc stays unprobed, for no foot (the body may reach over it, `overhang_radius_m`).
    /// Default 0.6 m: under perturbed rates and noise ditch-ford fell 5 times in 20 runs with
    /// the disc and never with this; sides of 0.45 m took so many probes that shallow-water
    /// ran out of time (RELIABILITY.md, stop 27).
    pub between_touches_m: f64,
    /// With `between_touches_m` on: the ground of a lone touch, the cell it hit.
    pub touch_radius_m: f64,
}

impl Default for ProbingConfig {
    fn default() -> Self {
        Self {
            verdict_radius_m: 0.2,
            overhang_radius_m: 0.35,
            verdict_ahead_m: 0.1,
            soft_verdict_radius_m: 0.6,
            soft_prior_radius_m: 1.5,
            soft_prior_score: 0.15,

            sliver_area_m2: 0.1,
            sliver_reach_m: 0.45,

            between_touches_m: 0.6,
            touch_radius_m: 0.03,
        }
    }
}

impl ProbingConfig {
    /// How far a verdict of collapsibility `c` speaks, with `c_max` the robot's capability.
    pub fn radius(&self, c: f64, c_max: f64) -> f64 {
        if c <= c_max {
            self.verdict_radius_m
        } else {
            self.soft_verdict_radius_m
        }
    }

    /// How far a record speaks: a probe by its verdict; a denial for its whole region (what the
    /// operator was asked about).
    pub fn record_radius(&self, kind: RecordKind, c: f64, c_max: f64) -> f64 {
        match kind {
            RecordKind::Probed => self.radius(c, c_max),
            RecordKind::Denied => f64::INFINITY,
        }
    }
}

/// What became of a probe request.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RecordKind {
    /// The probe ran; `collapsibility` is Eq. 5 of its force.
    Probed,
    /// The operator (or the policy's timeout) denied it: the region is avoided as if nothing held.
    Denied,
}

/// A verdict on a region, as the probing state machine reports it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RegionVerdict {
    pub probe_id: u64,
    pub region_id: u64,
    pub kind: RecordKind,
    pub spot: Position,
    pub collapsibility: f64,
    /// Where the robot's body centre stood when it probed (the verdict looks from there).
    pub from: Option<Position>,
}

/// A verdict and the ground it speaks for.
#[derive(Clone, Debug)]
pub struct ProbeRecord {
    pub probe_id: u64,
    pub region_id: u64,
    pub class: SemanticClass,
    pub kind: RecordKind,
    pub spot: Position,
    /// What the map is told: Eq. 5, or 1 for a denied region; an operator override replaces it.
    pub collapsibility: f64,
    pub tile: (i64, i64),
    /// Where the robot stood when it probed.
    pub from: Option<Position>,
    /// World lattice cells of the region.
    pub cells: HashSet<[i64; 2]>,
}

impl ProbeRecord {
    /// Whether the verdict speaks for ground at `p` (its radius, and for a verdict that holds,
    /// not past the spot as seen from where the robot stood: a hiker steps where the stick
    /// went, not beyond it).
    fn reaches(&self, p: Position, radius_m: f64, ahead_m: f64, holds: bool) -> bool {
        let d = p.distance_to(self.spot);
        if d > radius_m {
            return false;
        }
        match self.from {
            Some(from) if holds => {
                let (dx, dy) = (self.spot.x - from.x, self.spot.y - from.y);
                let len = dx.hypot(dy);
                len < 1e-9 || ((p.x - self.spot.x) * dx + (p.y - self.spot.y) * dy) / len <= ahead_m
            }
            _ => true,
        }
    }
}

/// The region ids a [`ProbingMap`] hands out stay unique for the agent's lifetime, so that the
/// base station and the operator can name a region after the map has moved.
#[derive(Debug, Default)]
pub struct ProbingMap {
    config: ProbingConfig,
    records: Vec<ProbeRecord>,
    next_region_id: u64,
    /// The current frame's unprobed regions, with their agent-wide ids.
    regions: Vec<(u64, Region)>,
    labels: Option<RegionLabels>,
    /// The class of every questionable cell left after this frame's verdicts (logical
    /// row-major over `classes_geometry`), for [`ProbingMap::component_at`].
    classes: Vec<Option<SemanticClass>>,
    classes_geometry: Option<terrain::grid_map::Geometry>,
    /// Per cell, what probing says of it (logical row-major over `classes_geometry`).
    ground: Vec<Ground>,
    /// Spots no safe pose let the arm reach, with their class: suspect ground (see
    /// [`ProbingMap::apply_soft_prior`]), and spots the probing planner does not choose again.
    unreachable: Vec<(SemanticClass, Position)>,
}

/// What probing says of a cell, for the motion layer.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Ground {
    /// Not questionable: probing has nothing to say.
    #[default]
    Plain,
    /// Questionable, and no verdict speaks for it.
    Unprobed,
    /// A verdict that the ground holds covers it.
    Covered,
    /// A verdict (or a denial) says it does not hold.
    Collapsing,
}

impl ProbingMap {
    pub fn new() -> Self {
        Self::with_config(ProbingConfig::default())
    }

    pub fn with_config(config: ProbingConfig) -> Self {
        Self {
            config,
            next_region_id: 1,
            ..Self::default()
        }
    }

    pub fn config(&self) -> &ProbingConfig {
        &self.config
    }

    pub fn records(&self) -> &[ProbeRecord] {
        &self.records
    }

    /// The spots where a probe found ground that holds (collapsibility at most `c_max`; an
    /// operator's override counts as the probe's verdict).
    pub fn holding_spots(&self, c_max: f64) -> impl Iterator<Item = Position> + '_ {
        self.records
            .iter()
            .filter(move |r| r.kind == RecordKind::Probed && r.collapsibility <= c_max)
            .map(|r| r.spot)
    }

    /// With feet only between touches ([`ProbingConfig::between_touches_m`]): how many of
    /// `track`'s points a probe at `candidate` that held would newly let a foot take (points
    /// that neither lie between touches of `class` that held nor on a lone touch's cell now,
    /// and would with `candidate` as one more such touch). The probing planner puts a
    /// foothold's probe where it opens most of the foot's way.
    pub fn between_gain(
        &self,
        class: SemanticClass,
        candidate: Position,
        track: &[Position],
        c_max: f64,
        resolution_m: f64,
    ) -> usize {
        let max_side = self.config.between_touches_m;
        if max_side <= 0.0 {
            return 0;
        }
        let spots: Vec<Position> = self
            .records
            .iter()
            .filter(|r| {
                r.class == class
                    && r.kind == RecordKind::Probed
                    && r.collapsibility <= c_max
                    // A triangle that encloses a point has every corner within a side of it.
                    && track.iter().any(|t| t.distance_to(r.spot) <= max_side)
            })
            .map(|r| r.spot)
            .collect();
        let tol = resolution_m * 0.25;
        let lone = self.config.touch_radius_m.max(resolution_m / 2.0);
        let enclosed = |p: Position, extra: Option<Position>| {
            let all: Vec<Position> = spots.iter().copied().chain(extra).collect();
            all.iter().any(|s| s.distance_to(p) <= lone)
                || (0..all.len()).any(|a| {
                    (a + 1..all.len()).any(|b| {
                        let (pa, pb) = (all[a], all[b]);
                        if pa.distance_to(pb) > max_side {
                            return false;
                        }
                        segment_distance(p, pa, pb) <= tol
                            || (b + 1..all.len()).any(|c| {
                                let pc = all[c];
                                pa.distance_to(pc) <= max_side
                                    && pb.distance_to(pc) <= max_side
                                    && inside_triangle(p, pa, pb, pc)
                            })
                    })
                })
        };
        track
            .iter()
            .filter(|&&p| !enclosed(p, None) && enclosed(p, Some(candidate)))
            .count()
    }

    pub fn regions(&self) -> &[(u64, Region)] {
        &self.regions
    }

    pub fn region(&self, id: u64) -> Option<&Region> {
        self.regions.iter().find(|(i, _)| *i == id).map(|(_, r)| r)
    }

    /// What probing says of cell `index` of the local map.
    pub fn ground_at(&self, index: Index) -> Ground {
        match self.classes_geometry {
            Some(g) if g.contains_index(index) => self
                .ground
                .get(g.linear(index))
                .copied()
                .unwrap_or_default(),
            _ => Ground::Plain,
        }
    }

    /// The record whose verdict covers cell `index`, if any.
    pub fn record_at(&self, index: Index) -> Option<&ProbeRecord> {
        let g = self.classes_geometry?;
        let cell = [
            g.origin_cell[0] + index.x as i64,
            g.origin_cell[1] + index.y as i64,
        ];
        self.records.iter().rev().find(|r| r.cells.contains(&cell))
    }

    /// The unprobed region covering cell `index` of the local map, if any.
    pub fn region_at(&self, index: Index) -> Option<u64> {
        let labels = self.labels.as_ref()?;
        match labels.at(index) {
            0 => None,
            local => self.regions.get(local as usize - 1).map(|(id, _)| *id),
        }
    }

    /// Writes every verdict into the map's collapsibility layer (growing each record over the
    /// touching cells of its class, tile and radius), judges slivers with the records they
    /// touch, then clusters what is left into regions: cells whose plants or water evidence
    /// reaches `questionable_probability`.
    pub fn update(
        &mut self,
        map: &mut GridMap,
        config: &TerrainConfig,
        questionable_probability: f32,
    ) {
        let known = questionable_probability;
        let c_id = map.ensure_layer(COLLAPSIBILITY);
        let g = *map.geometry();
        let c_max = config.traversability.max_collapsibility;
        let probing = self.config.clone();
        let ahead = self.config.verdict_ahead_m;
        let radius_of =
            move |r: &ProbeRecord| probing.record_radius(r.kind, r.collapsibility, c_max);
        // Cells that lost their collapsibility by leaving and re-entering the window come back
        // through the records, so the layer is rebuilt from them every frame.
        map.storage_mut(c_id).fill(f32::NAN);
        // The questionable classes, before this frame's verdicts (the growth below reads them),
        // with last frame's verdicts cleared first: ground a verdict no longer speaks for (a
        // new probe nearby took it back) is questionable again at once, not plain ground for a
        // frame.
        let mut classes = questionable_cells(map, known);
        // With feet only between touches: the cells of each class enclosed by touches of that
        // class that held.
        let between_on = self.config.between_touches_m > 0.0;
        let mut between = vec![false; g.width * g.height];
        if between_on {
            let spots: Vec<(SemanticClass, Position)> = self
                .records
                .iter()
                .filter(|r| r.kind == RecordKind::Probed && r.collapsibility <= c_max)
                .map(|r| (r.class, r.spot))
                .collect();
            for class in SemanticClass::ALL {
                let of_class: Vec<Position> = spots
                    .iter()
                    .filter(|(c, _)| *c == class)
                    .map(|(_, p)| *p)
                    .collect();
                mark_between(&g, &of_class, self.config.between_touches_m, |index| {
                    let i = g.linear(index);
                    if classes[i] == Some(class) {
                        between[i] = true;
                    }
                });
            }
        }
        let touch_radius = self.config.touch_radius_m;
        let max_side = self.config.between_touches_m;
        // Whether `record` speaks for cell `index` (at `p`): within its radius, not past its
        // spot; and a verdict that holds, with feet only between touches, only for the cell it
        // hit (or its touch radius) and for ground enclosed by touches (a triangle's inside is
        // not past its corners, and lies within a side of each of them).
        let covers = |record: &ProbeRecord, index: Index, p: Position, radius: f64, holds: bool| {
            if !(between_on && holds && record.kind == RecordKind::Probed) {
                return record.reaches(p, radius, ahead, holds);
            }
            if between[g.linear(index)] {
                return record.reaches(p, radius.max(max_side), f64::INFINITY, true);
            }
            (p.distance_to(record.spot) <= touch_radius || g.index_of(record.spot) == Some(index))
                && record.reaches(p, radius, ahead, true)
        };
        // Which record each cell belongs to (for the slivers).
        let mut owner = vec![usize::MAX; g.width * g.height];
        // Where probes found collapsing ground (and denials): a verdict that the ground holds
        // does not speak for a cell nearer to one of those of its class than to its own spot,
        // since the border between the two lies somewhere between them.
        let soft: Vec<(SemanticClass, Position)> = self
            .records
            .iter()
            .filter(|r| r.collapsibility > c_max)
            .map(|r| (r.class, r.spot))
            .collect();
        // ... and the other way round: a verdict that does not hold does not speak for a cell
        // nearer to a probe of its class that held (that ground stays unprobed, hard for the
        // body, and can be probed again; a wide disc of "collapsing" over a narrow ford closed
        // it for good).
        let firm: Vec<(SemanticClass, Position)> = self
            .records
            .iter()
            .filter(|r| r.kind == RecordKind::Probed && r.collapsibility <= c_max)
            .map(|r| (r.class, r.spot))
            .collect();
        // (An operator's denial speaks for its whole region.)
        let shadowed = |record: &ProbeRecord, p: Position| {
            let others = match (record.kind, record.collapsibility <= c_max) {
                (RecordKind::Denied, _) => return false,
                (_, true) => &soft,
                (_, false) => &firm,
            };
            let d = p.distance_to(record.spot);
            others
                .iter()
                .any(|(c, s)| *c == record.class && p.distance_to(*s) < d)
        };
        // Verdicts that hold first, those that do not after them: where both speak, the
        // cautious one is written last.
        let mut order: Vec<usize> = (0..self.records.len()).collect();
        order.sort_by_key(|&k| self.records[k].collapsibility > c_max);
        for k in order {
            let record = &mut self.records[k];
            let radius = radius_of(record);
            let holds = record.collapsibility <= c_max;
            let speaks_to_feet = holds && record.kind == RecordKind::Probed;
            if speaks_to_feet && between_on {
                // Ground no longer enclosed (an override took a corner back) is unprobed again.
                let stale: Vec<[i64; 2]> = record
                    .cells
                    .iter()
                    .copied()
                    .filter(|&cell| {
                        g.index_of_lattice(cell).is_some_and(|index| {
                            !covers(record, index, g.position_of(index), radius, holds)
                        })
                    })
                    .collect();
                for cell in stale {
                    record.cells.remove(&cell);
                }
            }
            let mut queue = VecDeque::new();
            for &cell in &record.cells {
                if let Some(index) = g.index_of_lattice(cell) {
                    if shadowed(record, g.position_of(index)) {
                        continue;
                    }
                    map.set(c_id, index, record.collapsibility as f32);
                    classes[g.linear(index)] = None;
                    owner[g.linear(index)] = k;
                    queue.push_back(index);
                }
            }
            if speaks_to_feet && between_on {
                // Ground between touches, connected to the spot or not (near a sharp corner no
                // cell's centre lies inside the triangle).
                for index in g.circle_indices(record.spot, radius.max(max_side)) {
                    let i = g.linear(index);
                    let p = g.position_of(index);
                    if between[i]
                        && classes[i] == Some(record.class)
                        && covers(record, index, p, radius, holds)
                        && !shadowed(record, p)
                    {
                        map.set(c_id, index, record.collapsibility as f32);
                        classes[i] = None;
                        owner[i] = k;
                        record.cells.insert([
                            g.origin_cell[0] + index.x as i64,
                            g.origin_cell[1] + index.y as i64,
                        ]);
                        queue.push_back(index);
                    }
                }
            }
            while let Some(at) = queue.pop_front() {
                for (dx, dy) in NEIGHBOURS_8 {
                    let (nx, ny) = (at.x as i64 + dx, at.y as i64 + dy);
                    if nx < 0 || ny < 0 || nx >= g.width as i64 || ny >= g.height as i64 {
                        continue;
                    }
                    let n = Index::new(nx as usize, ny as usize);
                    let i = g.linear(n);
                    // The radius bounds a verdict, not the tiles: a probe near a tile's edge
                    // speaks for the ground beside it across the edge as well.
                    let p = g.position_of(n);
                    if classes[i] == Some(record.class)
                        && covers(record, n, p, radius, holds)
                        && !shadowed(record, p)
                    {
                        classes[i] = None;
                        owner[i] = k;
                        record
                            .cells
                            .insert([g.origin_cell[0] + nx, g.origin_cell[1] + ny]);
                        map.set(c_id, n, record.collapsibility as f32);
                        queue.push_back(n);
                    }
                }
            }
        }
        let (mut regions, mut labels) = cluster(&classes, &g, &config.regions);
        // Slivers touching a record of their class within its reach are judged with it.
        let reach = self.config.sliver_reach_m;
        let mut judged = false;
        for region in &regions {
            if region.area_m2 >= self.config.sliver_area_m2 {
                continue;
            }
            let touching = region.cells.iter().find_map(|c| {
                NEIGHBOURS_8.iter().find_map(|(dx, dy)| {
                    let (nx, ny) = (c.x as i64 + dx, c.y as i64 + dy);
                    if nx < 0 || ny < 0 || nx >= g.width as i64 || ny >= g.height as i64 {
                        return None;
                    }
                    let k = owner[g.linear(Index::new(nx as usize, ny as usize))];
                    (k != usize::MAX && self.records[k].class == region.class).then_some(k)
                })
            });
            let Some(k) = touching else {
                continue;
            };
            // With feet only between touches, a verdict that holds judges no sliver: what it
            // does not enclose stays unprobed (the body reaches over it, a foot needs a probe).
            if between_on && self.records[k].collapsibility <= c_max {
                continue;
            }
            let reach = reach + radius_of(&self.records[k]) - self.config.verdict_radius_m;
            let holds = self.records[k].collapsibility <= c_max;
            let record = &mut self.records[k];
            if region
                .cells
                .iter()
                .any(|&c| !record.reaches(g.position_of(c), reach, ahead, holds))
            {
                continue;
            }
            for &c in &region.cells {
                record
                    .cells
                    .insert([g.origin_cell[0] + c.x as i64, g.origin_cell[1] + c.y as i64]);
                map.set(c_id, c, record.collapsibility as f32);
                classes[g.linear(c)] = None;
            }
            judged = true;
        }
        if judged {
            (regions, labels) = cluster(&classes, &g, &config.regions);
        }
        // Keep the ids of regions that persist: a region keeps the id of the previous frame's
        // region whose centroid lies nearest to its own, if within a cell or two.
        let previous = std::mem::take(&mut self.regions);
        let mut used = HashSet::new();
        self.regions = regions
            .into_iter()
            .map(|r| {
                let reuse = previous
                    .iter()
                    .filter(|(id, p)| p.class == r.class && !used.contains(id))
                    .map(|(id, p)| (*id, p.centroid.distance_to(r.centroid)))
                    .filter(|(_, d)| *d <= 0.3)
                    .min_by(|a, b| a.1.total_cmp(&b.1))
                    .map(|(id, _)| id);
                let id = reuse.unwrap_or_else(|| {
                    self.next_region_id += 1;
                    self.next_region_id - 1
                });
                used.insert(id);
                (id, r)
            })
            .collect();
        // What probing says of each cell: collapsing or covered where a verdict speaks,
        // confirmed where a probe touched the ground a foot will take, unprobed in a region.
        let n = g.width * g.height;
        self.ground.clear();
        self.ground.resize(n, Ground::Plain);
        for (i, &k) in owner.iter().enumerate() {
            if k != usize::MAX {
                self.ground[i] = if self.records[k].collapsibility > c_max {
                    Ground::Collapsing
                } else {
                    Ground::Covered
                };
            }
        }
        for i in 0..n {
            if self.ground[i] == Ground::Plain && labels.labels[i] != 0 {
                self.ground[i] = Ground::Unprobed;
            }
        }
        self.labels = Some(labels);
        self.classes = classes;
        self.classes_geometry = Some(g);
    }

    /// Notes a spot no safe pose let the arm reach. Nothing is written into the map's
    /// collapsibility (the ground may be firm, and seen from elsewhere reachable); the spot
    /// becomes suspect ground that the planners avoid where they can, and is not chosen again.
    pub fn note_unreachable(&mut self, class: SemanticClass, spot: Position) {
        self.unreachable.push((class, spot));
    }

    /// Whether `p` lies within the verdict radius of a spot noted unreachable (ground the robot
    /// gave up probing).
    pub fn given_up_near(&self, p: Position) -> bool {
        let r = self.config.overhang_radius_m;
        self.unreachable.iter().any(|(_, s)| s.distance_to(p) <= r)
    }

    /// The spots noted unreachable.
    pub fn unreachable(&self) -> impl Iterator<Item = Position> + '_ {
        self.unreachable.iter().map(|(_, p)| *p)
    }

    /// Caps the traversability of suspect ground (see [`ProbingConfig::soft_prior_radius_m`];
    /// around a spot noted unreachable, within the verdict radius): run after Algorithm 1 has
    /// written the layer.
    pub fn apply_soft_prior(&self, map: &mut GridMap, c_max: f64) {
        let Some(t_id) = map.layer_id(terrain::traversability::TRAVERSABILITY) else {
            return;
        };
        let Some(g) = self.classes_geometry.filter(|g| g == map.geometry()) else {
            return;
        };
        let score = self.config.soft_prior_score;
        let suspects = self
            .records
            .iter()
            .filter(|r| r.collapsibility > c_max)
            .map(|r| (r.class, r.spot, self.config.soft_prior_radius_m))
            .chain(
                self.unreachable
                    .iter()
                    .map(|&(c, p)| (c, p, self.config.overhang_radius_m)),
            );
        for (class, spot, r) in suspects {
            for index in g.circle_indices(spot, r) {
                let i = g.linear(index);
                if self.ground[i] == Ground::Unprobed && self.classes[i] == Some(class) {
                    let t = map.get(t_id, index).unwrap_or(f32::NAN);
                    if t.is_nan() || t > score {
                        map.set(t_id, index, score);
                    }
                }
            }
        }
    }

    /// The connected questionable ground of one class around `index`, across tile borders: the
    /// whole patch as the camera sees it, whose interior a probe spot is taken from (a tile's
    /// piece may be only the smeared rim of the patch).
    pub fn component_at(&self, index: Index) -> Option<(SemanticClass, Vec<Index>)> {
        let g = self.classes_geometry?;
        let class = (*self.classes.get(g.linear(index))?)?;
        let mut seen = HashSet::new();
        let mut queue = VecDeque::from([index]);
        seen.insert(index);
        let mut cells = Vec::new();
        while let Some(at) = queue.pop_front() {
            cells.push(at);
            for (dx, dy) in NEIGHBOURS_8 {
                let (nx, ny) = (at.x as i64 + dx, at.y as i64 + dy);
                if nx < 0 || ny < 0 || nx >= g.width as i64 || ny >= g.height as i64 {
                    continue;
                }
                let n = Index::new(nx as usize, ny as usize);
                if self.classes[g.linear(n)] == Some(class) && seen.insert(n) {
                    queue.push_back(n);
                }
            }
        }
        Some((class, cells))
    }

    /// Records a verdict for the current region `verdict.region_id`: its cells, as they are now,
    /// within the record's radius of the spot (see [`ProbingConfig::record_radius`]).
    pub fn record(
        &mut self,
        map: &GridMap,
        config: &TerrainConfig,
        verdict: RegionVerdict,
    ) -> bool {
        let RegionVerdict {
            probe_id,
            region_id,
            kind,
            spot,
            collapsibility,
            from,
        } = verdict;
        let Some(region) = self.region(region_id).cloned() else {
            return false;
        };
        let g = map.geometry();
        let tile_cells = config.regions.tile_cells(g.resolution_m);
        let tile = g
            .index_of(spot)
            .or_else(|| region.cells.first().copied())
            .map_or((0, 0), |i| tile_of(g, i, tile_cells));
        let radius = self.config.record_radius(
            kind,
            collapsibility,
            config.traversability.max_collapsibility,
        );
        let holds = kind == RecordKind::Probed
            && collapsibility <= config.traversability.max_collapsibility;
        let mut record = ProbeRecord {
            probe_id,
            region_id,
            class: region.class,
            kind,
            spot,
            collapsibility,
            tile,
            from,
            cells: HashSet::new(),
        };
        let ahead = self.config.verdict_ahead_m;
        let mut cells: HashSet<[i64; 2]> = region
            .cells
            .iter()
            .filter(|&&c| record.reaches(g.position_of(c), radius, ahead, holds))
            .map(|c| [g.origin_cell[0] + c.x as i64, g.origin_cell[1] + c.y as i64])
            .collect();
        if cells.is_empty() {
            // A spot off its region's cells (the region moved a cell since): the cell nearest it.
            if let Some(c) = region.cells.iter().min_by(|a, b| {
                g.position_of(**a)
                    .distance_to(spot)
                    .total_cmp(&g.position_of(**b).distance_to(spot))
            }) {
                cells.insert([g.origin_cell[0] + c.x as i64, g.origin_cell[1] + c.y as i64]);
            }
        }
        record.cells = cells;
        self.records.push(record);
        true
    }

    /// An operator's override of a verdict: `traversable` makes the region's ground count as
    /// hard (C = 0), `impassable` as nothing holding (C = 1). Returns whether the region was known.
    pub fn override_region(&mut self, region_id: u64, traversable: bool) -> bool {
        let mut found = false;
        for r in self.records.iter_mut().filter(|r| r.region_id == region_id) {
            r.collapsibility = if traversable { 0.0 } else { 1.0 };
            found = true;
        }
        found
    }
}

/// A touch farther than this from the aim did not test the aimed ground.
pub const MAX_TOUCH_OFFSET_M: f64 = 0.3;

/// Where a probe touched, and whether that lets its force's verdict stand.
#[derive(Clone, Debug, PartialEq)]
pub struct Touch {
    /// Where the tip stopped, on the ground plane (past the aim where the support lies below
    /// the ground the arm aimed at, a ford's bottom under the surface; short of it where it
    /// lies above); the aim when the arm does not say, or when the touch is too far from it to
    /// speak for it.
    pub spot: Position,
    /// Why a force that says "holds" must not be believed, if it must not.
    pub disqualified: Option<String>,
}

/// Calls `mark` for every cell of `g` whose centre lies inside a triangle of `spots` whose
/// sides are all at most `max_side_m`, or within a quarter of a cell of a segment between two
/// spots at most that far apart (ground between touches, see
/// [`ProbingConfig::between_touches_m`]). A cell may be marked more than once.
pub fn mark_between(
    g: &terrain::grid_map::Geometry,
    spots: &[Position],
    max_side_m: f64,
    mut mark: impl FnMut(Index),
) {
    let tol = g.resolution_m * 0.25;
    let near: Vec<Vec<usize>> = (0..spots.len())
        .map(|a| {
            (a + 1..spots.len())
                .filter(|&b| spots[a].distance_to(spots[b]) <= max_side_m)
                .collect()
        })
        .collect();
    let bbox = |pts: &[Position], grow: f64| {
        let (mut lo, mut hi) = (pts[0], pts[0]);
        for p in pts {
            lo = Position::new(lo.x.min(p.x), lo.y.min(p.y));
            hi = Position::new(hi.x.max(p.x), hi.y.max(p.y));
        }
        (
            Position::new(lo.x - grow, lo.y - grow),
            Position::new(hi.x + grow, hi.y + grow),
        )
    };
    for a in 0..spots.len() {
        for (j, &b) in near[a].iter().enumerate() {
            let (pa, pb) = (spots[a], spots[b]);
            let (lo, hi) = bbox(&[pa, pb], tol);
            for index in g.rect_indices(lo, hi) {
                if segment_distance(g.position_of(index), pa, pb) <= tol {
                    mark(index);
                }
            }
            for &c in &near[a][j + 1..] {
                let pc = spots[c];
                if pb.distance_to(pc) > max_side_m {
                    continue;
                }
                let (lo, hi) = bbox(&[pa, pb, pc], 0.0);
                for index in g.rect_indices(lo, hi) {
                    if inside_triangle(g.position_of(index), pa, pb, pc) {
                        mark(index);
                    }
                }
            }
        }
    }
}

/// Whether `p` lies inside the triangle `a b c` (either winding; its border included).
pub fn inside_triangle(p: Position, a: Position, b: Position, c: Position) -> bool {
    let side = |u: Position, v: Position| (v.x - u.x) * (p.y - u.y) - (v.y - u.y) * (p.x - u.x);
    let (d1, d2, d3) = (side(a, b), side(b, c), side(c, a));
    let negative = d1 < 0.0 || d2 < 0.0 || d3 < 0.0;
    let positive = d1 > 0.0 || d2 > 0.0 || d3 > 0.0;
    !(negative && positive)
}

/// The distance from `p` to the segment `a b`.
pub fn segment_distance(p: Position, a: Position, b: Position) -> f64 {
    let (dx, dy) = (b.x - a.x, b.y - a.y);
    let len2 = dx * dx + dy * dy;
    let t = if len2 < 1e-18 {
        0.0
    } else {
        (((p.x - a.x) * dx + (p.y - a.y) * dy) / len2).clamp(0.0, 1.0)
    };
    p.distance_to(Position::new(a.x + t * dx, a.y + t * dy))
}

/// Judges a probe's touch: `tip` is where the tip stopped (world, metres; `None` when the arm
/// does not report it), `surface_z` the surface the camera saw around the aim. A touch more
/// than [`MAX_TOUCH_OFFSET_M`] from the aim tested other ground; in water, a bottom met deeper
/// below the surface than the legs wade (`max_wade_depth_m`) does not bear a foot, whatever
/// the force (a tip that slides down a deep pool onto its bank reads hard).
pub fn judge_touch(
    aimed: Position,
    class: SemanticClass,
    tip: Option<[f64; 3]>,
    surface_z: Option<f64>,
    max_wade_depth_m: f64,
) -> Touch {
    let Some(tip) = tip.filter(|t| t.iter().all(|c| c.is_finite())) else {
        return Touch {
            spot: aimed,
            disqualified: None,
        };
    };
    let touched = Position::new(tip[0], tip[1]);
    let off = touched.distance_to(aimed);
    if off > MAX_TOUCH_OFFSET_M {
        return Touch {
            spot: aimed,
            disqualified: Some(format!(
                "the tip touched ({:.2}, {:.2}), {off:.2} m from its aim ({:.2}, {:.2})",
                touched.x, touched.y, aimed.x, aimed.y
            )),
        };
    }
    let depth = match (class, surface_z) {
        (SemanticClass::Water, Some(z)) if z.is_finite() => z - tip[2],
        _ => 0.0,
    };
    Touch {
        spot: touched,
        disqualified: (depth > max_wade_depth_m).then(|| {
            format!(
                "the tip met the bottom {depth:.2} m below the water's surface, deeper than the \
                 legs wade ({max_wade_depth_m:.2} m)"
            )
        }),
    }
}

/// Where to probe a region whose ground the robot's way crosses at `near`: the region's cell
/// nearest to `near` (method.md 5 picks the candidate nearest to the robot; we pick the one
/// nearest to where the path needs the verdict, so that the verdict covers the ground the feet
/// will take).
///
/// Candidates lie at least `inset_m` inside the region (an eroded region) where the region is
/// thick enough: its border cells are the least certain (depth noise at range smears the
/// semantic evidence a cell or more past the true edge), and a probe of the soil next to a soft
/// patch would open ground that is not soil. A region too thin for that is probed where its
/// evidence is strongest, the nearest among equals, and so is the rim of a thick one where no
/// interior spot will do. `exclude` lists spots already tried, and no candidate lies within
/// `separation_m` of one; `reachable` says which spots the arm can take (from where the robot
/// stands, or any).
#[allow(clippy::too_many_arguments)]
pub fn choose_probe_spot(
    class: SemanticClass,
    cells: &[Index],
    map: &GridMap,
    near: Position,
    inset_m: f64,
    exclude: &[Position],
    separation_m: f64,
    reachable: &dyn Fn(Position) -> bool,
) -> Option<Position> {
    probe_candidates(
        class,
        cells,
        map,
        near,
        inset_m,
        exclude,
        separation_m,
        f64::INFINITY,
    )
    .into_iter()
    .find(|p| reachable(*p))
}

/// The spots [`choose_probe_spot`] would take, best first, within `spread_m` of `near`.
#[allow(clippy::too_many_arguments)]
pub fn probe_candidates(
    class: SemanticClass,
    cells: &[Index],
    map: &GridMap,
    near: Position,
    inset_m: f64,
    exclude: &[Position],
    separation_m: f64,
    spread_m: f64,
) -> Vec<Position> {
    let g = map.geometry();
    let members: HashSet<Index> = cells.iter().copied().collect();
    let r = (inset_m / g.resolution_m).round().max(0.0) as i64;
    let inside = |c: &Index| {
        (-r..=r).all(|dy| {
            (-r..=r).all(|dx| {
                let (x, y) = (c.x as i64 + dx, c.y as i64 + dy);
                x >= 0 && y >= 0 && members.contains(&Index::new(x as usize, y as usize))
            })
        })
    };
    let interior: HashSet<Index> = cells.iter().copied().filter(inside).collect();
    // The interior first; then (a region too thin for an interior, or a thin part of one: the
    // rim left after probes of its inside, the smear past a patch's edge) the rim, where the
    // most certain cells come first: a rim's cell nearest to the robot is the least likely to
    // be what the region stands for (evidence in steps of 0.05, the nearest among equals). A
    // rim spot's verdict does not reach past it along the robot's way (`verdict_ahead_m`), so a
    // rim of soil probed hard does not open the patch behind it.
    let evidence = map.layer_id(match class {
        SemanticClass::Plants => terrain::semantics::PLANTS,
        SemanticClass::Water => terrain::semantics::WATER,
    });
    let rank = |cell: Index| -> (u8, i32) {
        if interior.contains(&cell) {
            return (0, 0);
        }
        let certainty = evidence
            .and_then(|id| map.get(id, cell))
            .filter(|v| v.is_finite())
            .map_or(0, |v| (v / 0.05).round() as i32);
        (1, -certainty)
    };
    let mut out: Vec<((u8, i32), f64, Position)> = cells
        .iter()
        .map(|&c| (c, g.position_of(c)))
        .filter(|(_, p)| {
            p.distance_to(near) <= spread_m
                && exclude.iter().all(|e| e.distance_to(*p) > separation_m)
        })
        .map(|(c, p)| (rank(c), p.distance_to(near), p))
        .collect();
    out.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)));
    // The rim only where no interior spot will do: a probe pose takes any spot of the list, and
    // a rim spot next to an interior one is a probe of the soil beside the patch.
    if out.first().is_some_and(|(rank, _, _)| rank.0 == 0) {
        out.retain(|(rank, _, _)| rank.0 == 0);
    }
    out.into_iter().map(|(_, _, p)| p).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use terrain::grid_map::Geometry;
    use terrain::semantics::PLANTS;

    fn plants_map(x0: f64, x1: f64) -> GridMap {
        let g = Geometry::new(0.05, 80, 40, Position::new(0.0, 0.0)).unwrap();
        let mut map = GridMap::new(g, &[PLANTS]).unwrap();
        let p = map.layer_id(PLANTS).unwrap();
        for y in 0..40 {
            for x in 0..80 {
                let c = g.position_of(Index::new(x, y));
                if c.x > x0 && c.x < x1 {
                    map.set(p, Index::new(x, y), 0.9);
                }
            }
        }
        map
    }

    #[test]
    fn a_probed_region_keeps_its_verdict_as_the_map_moves() {
        let config = TerrainConfig::default();
        let mut map = plants_map(1.0, 2.0);
        // A verdict wide enough to speak for the whole 1 x 2 m region.
        let mut probing = ProbingMap::with_config(ProbingConfig {
            verdict_radius_m: 2.0,
            verdict_ahead_m: 2.0,
            soft_verdict_radius_m: 2.0,
            ..disc()
        });
        probing.update(&mut map, &config, 0.7);
        assert_eq!(probing.regions().len(), 1);
        let (id, region) = probing.regions()[0].clone();
        assert_eq!(region.class, SemanticClass::Plants);
        let verdict = RegionVerdict {
            probe_id: 7,
            region_id: id,
            kind: RecordKind::Probed,
            spot: region.centroid,
            collapsibility: 0.84,
            from: None,
        };
        assert!(probing.record(&map, &config, verdict));
        probing.update(&mut map, &config, 0.7);
        assert!(
            probing.regions().is_empty(),
            "the probed region is no longer questionable"
        );
        assert_eq!(
            map.at_position(COLLAPSIBILITY, Position::new(1.5, 1.0)),
            Some(0.84)
        );
        // Move the map away (the region leaves the window) and back.
        map.move_to(Position::new(30.0, 1.0));
        map.move_to(Position::new(2.0, 1.0));
        let p = map.layer_id(PLANTS).unwrap();
        let g = *map.geometry();
        for y in 0..g.height {
            for x in 0..g.width {
                let c = g.position_of(Index::new(x, y));
                if c.x > 1.0 && c.x < 2.0 {
                    map.set(p, Index::new(x, y), 0.9);
                }
            }
        }
        probing.update(&mut map, &config, 0.7);
        assert_eq!(
            map.at_position(COLLAPSIBILITY, Position::new(1.5, 1.0)),
            Some(0.84)
        );
        // Overrides change what the map is told.
        assert!(probing.override_region(id, true));
        probing.update(&mut map, &config, 0.7);
        assert_eq!(
            map.at_position(COLLAPSIBILITY, Position::new(1.5, 1.0)),
            Some(0.0)
        );
    }

    /// The collapsibility the map holds at `(x, y)`, or NaN.
    fn c_at(map: &GridMap, x: f64, y: f64) -> f32 {
        map.at_position(COLLAPSIBILITY, Position::new(x, y))
            .unwrap_or(f32::NAN)
    }

    fn probe(probing: &mut ProbingMap, map: &GridMap, at: [f64; 2], c: f64, from: [f64; 2]) {
        let g = map.geometry();
        let index = g.index_of(Position::new(at[0], at[1])).unwrap();
        let region_id = probing.region_at(index).expect("a region at the spot");
        assert!(probing.record(
            map,
            &TerrainConfig::default(),
            RegionVerdict {
                probe_id: 1,
                region_id,
                kind: RecordKind::Probed,
                spot: Position::new(at[0], at[1]),
                collapsibility: c,
                from: Some(Position::new(from[0], from[1])),
            },
        ));
    }

    /// A plant strip from `x0` to `x1` with the given probes recorded in turn: each is
    /// (spot, collapsibility, where the robot stood), as the agent records them.
    /// The strip is probed with feet only between touches; [`disc_strip`] with a verdict's
    /// whole disc for feet.
    fn probed_strip(
        x0: f64,
        x1: f64,
        probes: &[([f64; 2], f64, [f64; 2])],
    ) -> (GridMap, ProbingMap, TerrainConfig) {
        probed_strip_with(ProbingConfig::default(), x0, x1, probes)
    }

    /// A verdict's whole disc for feet (`between_touches_m` off).
    fn disc() -> ProbingConfig {
        ProbingConfig {
            between_touches_m: 0.0,
            ..ProbingConfig::default()
        }
    }

    fn disc_strip(
        x0: f64,
        x1: f64,
        probes: &[([f64; 2], f64, [f64; 2])],
    ) -> (GridMap, ProbingMap, TerrainConfig) {
        probed_strip_with(disc(), x0, x1, probes)
    }

    fn probed_strip_with(
        probing: ProbingConfig,
        x0: f64,
        x1: f64,
        probes: &[([f64; 2], f64, [f64; 2])],
    ) -> (GridMap, ProbingMap, TerrainConfig) {
        let config = TerrainConfig::default();
        let mut map = plants_map(x0, x1);
        let mut probing = ProbingMap::with_config(probing);
        probing.update(&mut map, &config, 0.7);
        for &(at, c, from) in probes {
            probe(&mut probing, &map, at, c, from);
            probing.update(&mut map, &config, 0.7);
        }
        (map, probing, config)
    }

    #[test]
    fn with_feet_only_between_touches_a_foot_may_not_stand_beside_a_lone_touch_or_past_a_row() {
        use crate::motion::constraints::{ConstraintConfig, ConstraintMap, Fence, reason};
        // A plant strip from x = 1 to 3.5 m, probed from the west: a row of touches along
        // y = 1.0 (the rim of a ford, say, with a hidden edge just south of it) and two touches
        // north of it, 0.25 m apart. Every probe held.
        let config = ProbingConfig::default();
        assert!(config.between_touches_m >= 0.4);
        let (map, probing, terrain) = probed_strip(
            1.0,
            3.5,
            &[
                ([1.525, 1.025], 0.0, [0.8, 1.0]),
                ([1.775, 1.025], 0.0, [1.1, 1.0]),
                ([1.625, 1.225], 0.0, [1.0, 1.2]),
                ([2.025, 1.025], 0.0, [1.3, 1.0]),
                ([1.875, 1.225], 0.0, [1.2, 1.2]),
                ([2.975, 1.025], 0.0, [2.3, 1.0]),
            ],
        );
        let constraints = ConstraintConfig {
            max_collapsibility: terrain.traversability.max_collapsibility,
            ..ConstraintConfig::default()
        };
        let m = ConstraintMap::build(&map, Some(&probing), &Fence::default(), &constraints);
        // Inside the triangles and on the row's segments: a foot may stand there.
        for (x, y) in [
            (1.625, 1.125),
            (1.775, 1.175),
            (1.675, 1.025),
            (1.925, 1.075),
        ] {
            assert_eq!(c_at(&map, x, y), 0.0, "({x}, {y}) lies between touches");
            assert_eq!(m.flags_at(x, y), 0, "({x}, {y}) lies between touches");
        }
        // A cell south of the row, 0.05 m from a touch (inside the old disc of 0.2 m), and
        // beside the lone touch at x = 2.975: the body may reach over them, a foot may not.
        for (x, y) in [
            (1.675, 0.975),
            (1.525, 0.925),
            (2.975, 1.125),
            (2.875, 1.025),
        ] {
            assert!(
                c_at(&map, x, y).is_nan(),
                "({x}, {y}) is not between touches"
            );
            assert_eq!(m.flags_at(x, y), reason::FOOTHOLD, "({x}, {y})");
        }
        // The lone touch's own cell is ground a foot may take.
        assert_eq!(c_at(&map, 2.975, 1.025), 0.0);
        // A probe that opens the foot's way: on the track west of the lone touch, a spot
        // beside the row's end closes a triangle over the track; one far off opens nothing.
        let track: Vec<Position> = (0..6)
            .map(|k| Position::new(2.05 + 0.05 * k as f64, 1.1))
            .collect();
        let c_max = terrain.traversability.max_collapsibility;
        let class = SemanticClass::Plants;
        assert!(c_at(&map, 2.075, 1.125).is_nan());
        let opens = probing.between_gain(class, Position::new(2.175, 1.225), &track, c_max, 0.05);
        assert!(
            opens >= 1,
            "a corner over the track opens {opens} of its points"
        );
        assert_eq!(
            probing.between_gain(class, Position::new(3.3, 1.8), &track, c_max, 0.05),
            0
        );
    }

    #[test]
    fn ground_between_touches_is_what_their_triangles_and_segments_enclose() {
        let g = Geometry::new(0.05, 40, 40, Position::new(0.0, 0.0)).unwrap();
        let (a, b, c) = (
            Position::new(0.525, 0.525),
            Position::new(0.925, 0.525),
            Position::new(0.725, 0.875),
        );
        let mut marked = HashSet::new();
        mark_between(&g, &[a, b, c], 0.45, |i| {
            marked.insert(i);
        });
        let at = |x: f64, y: f64| marked.contains(&g.index_of(Position::new(x, y)).unwrap());
        assert!(at(0.725, 0.675), "the centroid");
        assert!(at(0.625, 0.525), "on a side");
        assert!(!at(0.725, 0.475), "below the base");
        assert!(!at(0.975, 0.875), "outside");
        // Sides longer than the limit enclose nothing.
        marked.clear();
        mark_between(&g, &[a, b, c], 0.3, |i| {
            marked.insert(i);
        });
        assert!(marked.is_empty());
        assert!(inside_triangle(Position::new(0.7, 0.6), a, b, c));
        assert!(inside_triangle(Position::new(0.7, 0.6), c, b, a));
        assert!((segment_distance(Position::new(0.7, 0.625), a, b) - 0.1).abs() < 1e-9);
    }

    #[test]
    fn a_verdict_speaks_for_a_small_disc_and_not_past_the_spot() {
        // A plant strip from x = 1 to 3.5 m; the robot probed (1.5, 1.0) from (0.8, 1.0).
        let (map, probing, _) = disc_strip(1.0, 3.5, &[([1.5, 1.0], 0.0, [0.8, 1.0])]);
        let r = probing.config().verdict_radius_m;
        let ahead = probing.config().verdict_ahead_m;
        // Behind and beside the spot, within the radius: the verdict speaks.
        assert_eq!(c_at(&map, 1.5 - r + 0.05, 1.0), 0.0);
        assert_eq!(c_at(&map, 1.5, 1.0 + r - 0.05), 0.0);
        // Past the spot as the robot saw it, or past the radius: it does not.
        assert!(c_at(&map, 1.5 + ahead + 0.05, 1.0).is_nan());
        assert!(c_at(&map, 1.5, 1.0 + r + 0.05).is_nan());
        // That ground is still questionable: a region, with a probe of its own to come.
        let g = *map.geometry();
        let beyond = g.index_of(Position::new(2.5, 1.0)).unwrap();
        assert!(probing.region_at(beyond).is_some());
        assert_eq!(probing.ground_at(beyond), Ground::Unprobed);
    }

    #[test]
    fn the_body_may_reach_over_ground_beside_a_touch_that_held_its_feet_may_not() {
        use crate::motion::constraints::{ConstraintConfig, ConstraintMap, Fence, Sweep, reason};
        use crate::motion::shield::Motion;
        use hardware::{ArmGeometry, BaseLimits, Body, Pose2};
        // A plant strip from x = 1.3 to 3.5 m; two probes along y = 1.0 held.
        let (map, probing, config) = disc_strip(
            1.3,
            3.5,
            &[
                ([1.5, 1.0], 0.0, [0.8, 1.0]),
                ([1.85, 1.0], 0.0, [1.2, 1.0]),
            ],
        );
        let (r, overhang) = (
            probing.config().verdict_radius_m,
            probing.config().overhang_radius_m,
        );
        let constraints = ConstraintConfig {
            max_collapsibility: config.traversability.max_collapsibility,
            ..ConstraintConfig::default()
        };
        let m = ConstraintMap::build(&map, Some(&probing), &Fence::default(), &constraints);
        // Within a verdict's radius: free. In the ring out to the overhang radius: no foot.
        // Past it: hard for the whole body.
        assert_eq!(m.flags_at(1.5, 1.0 + r - 0.03), 0);
        assert_eq!(m.flags_at(1.5, 1.0 + r + 0.04), reason::FOOTHOLD);
        assert_eq!(m.flags_at(1.5, 1.0 + overhang - 0.03), reason::FOOTHOLD);
        assert_ne!(m.flags_at(1.5, 1.0 + overhang + 0.05) & reason::UNPROBED, 0);
        assert_eq!(reason::FOOTHOLD & reason::BOX, 0);
        // A body between the two spots: its box lies within the two overhang discs and touches
        // nothing hard; its feet stand in the rings and are refused.
        let body = Body::new(BaseLimits::default(), ArmGeometry::default());
        let between = Pose2::new(1.675, 1.1, 0.0);
        assert!(!m.box_touches_hard(&body.box_at(between, 0.0)));
        let sweep = Sweep {
            margin_m: 0.0,
            step_m: 0.05,
        };
        let motion = Motion::from(&m, &body, Pose2::new(0.5, 1.0, 0.0), sweep, None);
        let refused = motion.feet_allowed(&m, &body, between).unwrap_err();
        assert_eq!(refused.reasons, reason::FOOTHOLD);
        // Rear feet on the bank, front feet inside the first verdict's disc: allowed.
        let entering = Pose2::new(1.5 - body.half_length_m(), 1.0, 0.0);
        assert!(body.feet_at(entering).iter().any(|f| f[0] > 1.35));
        assert!(!m.box_touches_hard(&body.box_at(entering, 0.0)));
        assert!(motion.feet_allowed(&m, &body, entering).is_ok());
        // The relaxed map (where the robot would go if unprobed ground held) has no ring.
        let mut relaxed = m.clone();
        relaxed.rebuild_relaxed(&map, &probing, &Fence::default(), &constraints, 2.0);
        assert_eq!(relaxed.flags_at(1.5, 1.0 + r + 0.04), 0);
    }

    #[test]
    fn ground_a_verdict_yields_to_a_nearer_one_is_never_plain_ground_meanwhile() {
        // A probe held at (1.6, 1.0); then one beside it, 0.3 m off, did not. Ground of the
        // first disc nearer the second spot is the second verdict's at once: the frame the
        // verdict arrives, not one frame later (for that frame it was plain ground, which
        // constrains no foot).
        let (map, probing, config) = disc_strip(
            1.0,
            3.5,
            &[
                ([1.6, 1.0], 0.0, [0.9, 1.0]),
                ([1.6, 1.3], 0.95, [0.9, 1.3]),
            ],
        );
        let g = *map.geometry();
        let taken = g.index_of(Position::new(1.6, 1.18)).unwrap();
        let p = g.position_of(taken);
        assert!(p.distance_to(Position::new(1.6, 1.0)) <= probing.config().verdict_radius_m);
        assert_eq!(probing.ground_at(taken), Ground::Collapsing);
        assert!(c_at(&map, p.x, p.y) > config.traversability.max_collapsibility as f32);
        // ... and the first verdict keeps the ground nearer its own spot.
        let kept = g.index_of(Position::new(1.6, 1.05)).unwrap();
        assert_eq!(probing.ground_at(kept), Ground::Covered);
    }

    #[test]
    fn a_verdict_that_holds_yields_to_a_collapsing_one_nearer_the_ground() {
        // Two probes 0.4 m apart on one strip: the first held, the second did not. Ground
        // nearer the second spot is not the first's to speak for.
        let (mut map, probing, config) = disc_strip(
            1.0,
            3.5,
            &[
                ([1.6, 1.0], 0.0, [0.9, 1.0]),
                ([2.0, 1.0], 0.95, [1.3, 1.0]),
            ],
        );
        let c_max = config.traversability.max_collapsibility as f32;
        assert_eq!(c_at(&map, 1.45, 1.0), 0.0);
        // 1.75 m is within the first verdict's radius but nearer the second spot... barely not:
        // 1.85 m is.
        assert!(c_at(&map, 1.85, 1.0) > c_max);
        // ... and the collapsing verdict, wider, does not speak for ground nearer the first
        // spot, though within its radius: (1.62, 1.0) is the first's (within its radius, at
        // the spot as the robot saw it), (1.76, 1.3) neither's (unprobed, to be probed again).
        assert_eq!(c_at(&map, 1.62, 1.0), 0.0);
        let g = *map.geometry();
        let beside = g.index_of(Position::new(1.76, 1.3)).unwrap();
        let p = g.position_of(beside);
        let (to_held, to_soft) = (
            p.distance_to(Position::new(1.6, 1.0)),
            p.distance_to(Position::new(2.0, 1.0)),
        );
        assert!(to_held < to_soft && to_soft < probing.config().soft_verdict_radius_m);
        assert!(to_held > probing.config().verdict_radius_m);
        assert_eq!(probing.ground_at(beside), Ground::Unprobed);
        // Unprobed ground near the collapsing spot is suspect: it scores low for the planners.
        let t_id = map.ensure_layer(terrain::traversability::TRAVERSABILITY);
        map.storage_mut(t_id).fill(0.8);
        probing.apply_soft_prior(&mut map, config.traversability.max_collapsibility);
        let t = map
            .at_position(
                terrain::traversability::TRAVERSABILITY,
                Position::new(3.2, 1.0),
            )
            .unwrap_or(f32::NAN);
        assert!(t <= probing.config().soft_prior_score, "{t}");
    }

    #[test]
    fn a_sliver_is_judged_with_the_verdict_beside_it() {
        // A strip from x = 1.0 to 1.55 m cut by the splitting tiles (0.5 m) at x = 1.5: the
        // pieces east of that line are slivers of 0.05 x 0.5 m. A verdict whose disc (0.2 m)
        // ends just short of the sliver beside it leaves that sliver, which is then judged with
        // it rather than asked about on its own; the slivers farther away stay questionable.
        let config = TerrainConfig {
            regions: terrain::regions::RegionConfig {
                max_region_area_m2: 0.25,
                min_cells: 1,
                ..Default::default()
            },
            ..TerrainConfig::default()
        };
        let mut map = plants_map(1.0, 1.55);
        let mut probing = ProbingMap::with_config(ProbingConfig {
            verdict_radius_m: 0.2,
            verdict_ahead_m: 1.0,
            sliver_reach_m: 0.5,
            ..disc()
        });
        probing.update(&mut map, &config, 0.7);
        let sliver_area = probing.config().sliver_area_m2;
        let slivers = |p: &ProbingMap| {
            p.regions()
                .iter()
                .filter(|(_, r)| r.area_m2 < sliver_area)
                .map(|(_, r)| r.centroid)
                .collect::<Vec<_>>()
        };
        let before = slivers(&probing);
        assert_eq!(before.len(), 4, "{before:?}");
        // Probed from the south at (1.3, 0.75): the sliver of the tile row 0.5 .. 1.0 m lies
        // beside the spot, within 0.5 m of it.
        let g = *map.geometry();
        let index = g.index_of(Position::new(1.3, 0.75)).unwrap();
        let probe_south = |probing: &mut ProbingMap, map: &GridMap| {
            let region_id = probing.region_at(index).unwrap();
            assert!(probing.record(
                map,
                &config,
                RegionVerdict {
                    probe_id: 1,
                    region_id,
                    kind: RecordKind::Probed,
                    spot: Position::new(1.3, 0.75),
                    collapsibility: 0.0,
                    from: Some(Position::new(1.3, 0.05)),
                },
            ));
        };
        probe_south(&mut probing, &map);
        probing.update(&mut map, &config, 0.7);
        let after = slivers(&probing);
        assert_eq!(after.len(), 3, "{after:?}");
        assert!(after.iter().all(|c| (c.y - 0.75).abs() > 0.3), "{after:?}");
        assert_eq!(c_at(&map, 1.525, 0.75), 0.0);

        // With feet only between touches, a lone touch that held judges no sliver: the one
        // beside the spot stays unprobed.
        let mut map = plants_map(1.0, 1.55);
        let mut probing = ProbingMap::with_config(ProbingConfig {
            verdict_radius_m: 0.2,
            verdict_ahead_m: 1.0,
            sliver_reach_m: 0.5,
            ..ProbingConfig::default()
        });
        probing.update(&mut map, &config, 0.7);
        probe_south(&mut probing, &map);
        probing.update(&mut map, &config, 0.7);
        assert!(c_at(&map, 1.525, 0.75).is_nan());
        assert_eq!(c_at(&map, 1.3, 0.75), 0.0);
    }

    #[test]
    fn a_touch_speaks_from_where_the_tip_stopped() {
        let aimed = Position::new(1.0, 2.0);
        // No travel reported: the aim.
        let t = judge_touch(aimed, SemanticClass::Water, None, Some(0.0), 0.15);
        assert_eq!(t.spot, aimed);
        assert!(t.disqualified.is_none());
        // A ford's bottom 0.08 m down, met 0.07 m past the aim: it holds, from there.
        let t = judge_touch(
            aimed,
            SemanticClass::Water,
            Some([1.07, 2.0, -0.08]),
            Some(0.0),
            0.15,
        );
        assert!((t.spot.x - 1.07).abs() < 1e-12 && t.disqualified.is_none());
        // A bottom 0.3 m down (the tip slid down a pool's wall onto its bank): it does not.
        let t = judge_touch(
            aimed,
            SemanticClass::Water,
            Some([1.2, 2.0, -0.3]),
            Some(0.0),
            0.15,
        );
        assert!(t.disqualified.unwrap().contains("0.30 m below"));
        // Plants: the surface the camera sees is the canopy, so depth says nothing.
        let t = judge_touch(
            aimed,
            SemanticClass::Plants,
            Some([1.1, 2.0, -0.3]),
            Some(0.0),
            0.15,
        );
        assert!(t.disqualified.is_none());
        // A touch 0.45 m away tested other ground, whatever the class.
        let t = judge_touch(
            aimed,
            SemanticClass::Plants,
            Some([1.45, 2.0, 0.0]),
            None,
            0.15,
        );
        assert_eq!(t.spot, aimed);
        assert!(t.disqualified.unwrap().contains("0.45 m from its aim"));
    }
}
