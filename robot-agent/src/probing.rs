//! The probing planner's map side (method.md 5): questionable regions in the local map, the
//! verdicts of past probes written back into it, and the choice of where to probe next.
//!
//! A probe's verdict belongs to the region it was taken in, and to nothing else: the record keeps
//! the region's cells on the world lattice, so the verdict survives the robot-centric map moving
//! away and back. As more of a patch comes into view, cells of the same class that touch a probed
//! region and lie in its splitting tile (`terrain::regions::tile_of`) join it; a patch larger than
//! a tile needs a probe per tile, so that one probe never speaks for ground it never touched.

use std::collections::{HashSet, VecDeque};

use hardware::{ArmGeometry, ArmJoints, RigidTransform};
use serde::{Deserialize, Serialize};
use terrain::config::TerrainConfig;
use terrain::grid_map::{GridMap, Index, Position};
use terrain::regions::{NEIGHBOURS_8, Region, RegionLabels, cluster, questionable_cells, tile_of};
use terrain::semantics::SemanticClass;
use terrain::traversability::COLLAPSIBILITY;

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
    /// World lattice cells of the region.
    pub cells: HashSet<[i64; 2]>,
}

/// The region ids a [`ProbingMap`] hands out stay unique for the agent's lifetime, so that the
/// base station and the operator can name a region after the map has moved.
#[derive(Debug, Default)]
pub struct ProbingMap {
    records: Vec<ProbeRecord>,
    next_region_id: u64,
    /// The current frame's unprobed regions, with their agent-wide ids.
    regions: Vec<(u64, Region)>,
    labels: Option<RegionLabels>,
}

impl ProbingMap {
    pub fn new() -> Self {
        Self {
            next_region_id: 1,
            ..Self::default()
        }
    }

    pub fn records(&self) -> &[ProbeRecord] {
        &self.records
    }

    pub fn regions(&self) -> &[(u64, Region)] {
        &self.regions
    }

    pub fn region(&self, id: u64) -> Option<&Region> {
        self.regions.iter().find(|(i, _)| *i == id).map(|(_, r)| r)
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
    /// touching cells of its class and tile), then clusters what is left into regions: cells
    /// whose plants or water evidence reaches `questionable_probability`.
    pub fn update(
        &mut self,
        map: &mut GridMap,
        config: &TerrainConfig,
        questionable_probability: f32,
    ) {
        let known = questionable_probability;
        let tile_cells = config.regions.tile_cells(map.resolution_m());
        let c_id = map.ensure_layer(COLLAPSIBILITY);
        let g = *map.geometry();
        // The unprobed classes, before this frame's verdicts; the growth below reads them.
        let mut classes = questionable_cells(map, known);
        // Cells that lost their collapsibility by leaving and re-entering the window come back
        // through the records, so the layer is rebuilt from them every frame.
        map.storage_mut(c_id).fill(f32::NAN);
        for record in &mut self.records {
            let mut queue = VecDeque::new();
            for &cell in &record.cells {
                if let Some(index) = g.index_of_lattice(cell) {
                    map.set(c_id, index, record.collapsibility as f32);
                    classes[g.linear(index)] = None;
                    queue.push_back(index);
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
                    if classes[i] == Some(record.class) && tile_of(&g, n, tile_cells) == record.tile
                    {
                        classes[i] = None;
                        record
                            .cells
                            .insert([g.origin_cell[0] + nx, g.origin_cell[1] + ny]);
                        map.set(c_id, n, record.collapsibility as f32);
                        queue.push_back(n);
                    }
                }
            }
        }
        let (regions, labels) = cluster(&classes, &g, &config.regions);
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
        self.labels = Some(labels);
    }

    /// Records a verdict for the current region `verdict.region_id` (its cells, as they are
    /// now).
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
        self.records.push(ProbeRecord {
            probe_id,
            region_id,
            class: region.class,
            kind,
            spot,
            collapsibility,
            tile,
            cells: region
                .cells
                .iter()
                .map(|c| [g.origin_cell[0] + c.x as i64, g.origin_cell[1] + c.y as i64])
                .collect(),
        });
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

/// Where to probe a region from where the robot stands: the region's cell within the arm's reach
/// nearest to the robot (method.md 5: "pick the candidate nearest to the robot"), with the joint
/// angles that reach it.
///
/// Candidates lie at least `inset_m` inside the region (an eroded region) where the region is
/// thick enough: its border cells are the least certain (depth noise at range smears the
/// semantic evidence a cell or more past the true edge), and a probe of the soil next to a soft
/// patch would open the whole patch.
pub fn choose_probe_spot(
    region: &Region,
    map: &GridMap,
    world_from_body: &RigidTransform,
    arm: &ArmGeometry,
    ground_z_m: f64,
    inset_m: f64,
) -> Option<(Position, ArmJoints)> {
    let g = map.geometry();
    let members: HashSet<Index> = region.cells.iter().copied().collect();
    let r = (inset_m / g.resolution_m).round().max(0.0) as i64;
    let inside = |c: &Index| {
        (-r..=r).all(|dy| {
            (-r..=r).all(|dx| {
                let (x, y) = (c.x as i64 + dx, c.y as i64 + dy);
                x >= 0 && y >= 0 && members.contains(&Index::new(x as usize, y as usize))
            })
        })
    };
    let interior: Vec<Index> = region.cells.iter().copied().filter(inside).collect();
    let thin = interior.is_empty();
    let candidates = if thin { &region.cells } else { &interior };
    // A region too thin to have an interior is often the smeared rim of a patch (or the patch's
    // edge where a tile cuts it): its cell nearest to the robot is the least likely to be what
    // the region stands for, and a probe there reads the firm ground beside the patch while the
    // verdict opens the whole region. There the most certain cells are probed first (evidence
    // in steps of 0.05, the nearest among equals).
    let evidence = map.layer_id(match region.class {
        SemanticClass::Plants => terrain::semantics::PLANTS,
        SemanticClass::Water => terrain::semantics::WATER,
    });
    let certainty = |cell: Index| -> i32 {
        if !thin {
            return 0;
        }
        evidence
            .and_then(|id| map.get(id, cell))
            .filter(|v| v.is_finite())
            .map_or(0, |v| (v / 0.05).round() as i32)
    };
    let body_from_world = world_from_body.inverse();
    let robot = Position::new(
        world_from_body.translation_m[0],
        world_from_body.translation_m[1],
    );
    let mut best: Option<((i32, f64), Position, ArmJoints)> = None;
    for &cell in candidates {
        let p = g.position_of(cell);
        // Most certain first (thin regions only), then nearest.
        let key = (-certainty(cell), p.distance_to(robot));
        if best
            .as_ref()
            .is_some_and(|(bk, _, _)| bk.0 < key.0 || (bk.0 == key.0 && bk.1 <= key.1))
        {
            continue;
        }
        let target = body_from_world.transform_point([p.x, p.y, ground_z_m]);
        if let Ok(joints) = arm.joints_for_target(target) {
            best = Some((key, p, joints));
        }
    }
    best.map(|(_, p, j)| (p, j))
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
        let mut probing = ProbingMap::new();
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

    #[test]
    fn ground_beyond_the_probed_tile_needs_its_own_probe() {
        // A 3 m long strip with 1 m^2 tiles: probing the first tile leaves the rest questionable.
        let config = TerrainConfig {
            regions: terrain::regions::RegionConfig {
                max_region_area_m2: 1.0,
                ..Default::default()
            },
            ..TerrainConfig::default()
        };
        let mut map = plants_map(0.0, 4.0);
        let mut probing = ProbingMap::new();
        probing.update(&mut map, &config, 0.7);
        let first = probing.regions().len();
        assert!(first >= 4, "{first}");
        let (id, r) = probing.regions()[0].clone();
        probing.record(
            &map,
            &config,
            RegionVerdict {
                probe_id: 1,
                region_id: id,
                kind: RecordKind::Probed,
                spot: r.centroid,
                collapsibility: 0.1,
            },
        );
        probing.update(&mut map, &config, 0.7);
        assert_eq!(probing.regions().len(), first - 1);
    }
}
