//! Connected regions of questionable cells, and the probe candidates in them (method.md 5).
//!
//! A questionable cell is one whose semantic class is known (plants or water) and that no probe
//! has spoken for yet. Cells of one class that touch (8-connected) form a region. A region larger
//! than `max_region_area_m2` is split along a square tiling so that one probe does not speak for
//! ground it never touched; each tile's connected pieces become regions of their own. Each region
//! has an id (unique within one call), its cells, its area, centroid, bounding box and outline
//! (a closed polygon along cell borders, counter-clockwise), and can be down-sampled into
//! candidate probe spots.

use std::collections::{HashMap, VecDeque};

use serde::{Deserialize, Serialize};

use crate::grid_map::{Geometry, GridMap, Index, Position};
use crate::semantics::{PLANTS, SemanticClass, WATER, known_class};
use crate::traversability::COLLAPSIBILITY;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RegionConfig {
    /// Regions with fewer cells are noise, not terrain (a few stray pixels).
    pub min_cells: usize,
    /// Larger regions are split into tiles of about this area.
    pub max_region_area_m2: f64,
    /// Candidate probe spots are this far apart.
    pub candidate_spacing_m: f64,
}

impl Default for RegionConfig {
    fn default() -> Self {
        Self {
            min_cells: 6,
            max_region_area_m2: 4.0,
            candidate_spacing_m: 0.3,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Region {
    /// 1-based, unique within one [`find_regions`] call; 0 in [`RegionLabels`] means "none".
    pub id: u32,
    pub class: SemanticClass,
    pub cells: Vec<Index>,
    pub area_m2: f64,
    pub centroid: Position,
    pub bbox_min: Position,
    pub bbox_max: Position,
    /// The outer boundary along cell borders, counter-clockwise, without repeating the first
    /// vertex; collinear vertices removed.
    pub outline: Vec<Position>,
}

impl RegionConfig {
    /// Side of the splitting tiles, in cells.
    pub fn tile_cells(&self, resolution_m: f64) -> usize {
        ((self.max_region_area_m2.max(resolution_m * resolution_m)).sqrt() / resolution_m)
            .floor()
            .max(1.0) as usize
    }
}

/// The splitting tile of a cell. Tiles lie on the world lattice, not on the map's window, so a
/// robot-centric map that moves splits a patch of ground the same way every time.
pub fn tile_of(geometry: &Geometry, index: Index, tile_cells: usize) -> (i64, i64) {
    let t = tile_cells.max(1) as i64;
    (
        (geometry.origin_cell[0] + index.x as i64).div_euclid(t),
        (geometry.origin_cell[1] + index.y as i64).div_euclid(t),
    )
}

/// Region ids per cell, logical row-major (`labels[y * width + x]`), 0 where there is none.
#[derive(Clone, Debug, PartialEq)]
pub struct RegionLabels {
    pub width: usize,
    pub height: usize,
    pub labels: Vec<u32>,
}

impl RegionLabels {
    pub fn at(&self, index: Index) -> u32 {
        if index.x < self.width && index.y < self.height {
            self.labels[index.y * self.width + index.x]
        } else {
            0
        }
    }
}

/// The class of every questionable cell of `map` (logical row-major), from its `plants`, `water`
/// and `collapsibility` layers: probed cells are not questionable any more.
pub fn questionable_cells(map: &GridMap, known_probability: f32) -> Vec<Option<SemanticClass>> {
    let (w, h) = (map.width(), map.height());
    let read = |name: &str| map.layer_id(name).map(|id| map.to_row_major(id));
    let plants = read(PLANTS);
    let water = read(WATER);
    let probed = read(COLLAPSIBILITY);
    let at = |l: &Option<Vec<f32>>, i: usize| l.as_ref().map_or(f32::NAN, |v| v[i]);
    (0..w * h)
        .map(|i| {
            if at(&probed, i).is_finite() {
                None
            } else {
                known_class(at(&plants, i), at(&water, i), known_probability)
            }
        })
        .collect()
}

/// Clusters questionable cells into regions (see the module documentation).
pub fn find_regions(
    map: &GridMap,
    known_probability: f32,
    config: &RegionConfig,
) -> (Vec<Region>, RegionLabels) {
    let classes = questionable_cells(map, known_probability);
    cluster(&classes, map.geometry(), config)
}

/// [`find_regions`] on a plain class grid (logical row-major over `geometry`).
pub fn cluster(
    classes: &[Option<SemanticClass>],
    geometry: &Geometry,
    config: &RegionConfig,
) -> (Vec<Region>, RegionLabels) {
    let (w, h) = (geometry.width, geometry.height);
    assert_eq!(classes.len(), w * h, "one class per cell");
    let res = geometry.resolution_m;
    let tile_cells = config.tile_cells(res);
    let mut labels = vec![0_u32; w * h];
    let mut regions = Vec::new();
    let mut queue = VecDeque::new();
    let mut components = Vec::new();
    // First pass: plain connected components; second, per component, split if too large.
    let mut seen = vec![false; w * h];
    for start in 0..w * h {
        let Some(class) = classes[start] else {
            continue;
        };
        if seen[start] {
            continue;
        }
        let cells = flood(start, w, h, &mut seen, &mut queue, |i| {
            classes[i] == Some(class)
        });
        components.push((class, cells));
    }
    let mut in_piece = vec![false; w * h];
    for (class, cells) in components {
        let area = cells.len() as f64 * res * res;
        let pieces: Vec<Vec<usize>> = if area > config.max_region_area_m2 {
            // Group by tile, then split each tile's share into its connected pieces.
            let mut by_tile: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
            for &i in &cells {
                by_tile
                    .entry(tile_of(geometry, Index::new(i % w, i / w), tile_cells))
                    .or_default()
                    .push(i);
            }
            let mut tiles: Vec<_> = by_tile.into_iter().collect();
            tiles.sort_by_key(|(k, _)| (k.1, k.0));
            let mut pieces = Vec::new();
            for (_, tile) in tiles {
                for &i in &tile {
                    in_piece[i] = true;
                }
                for &i in &tile {
                    if !in_piece[i] {
                        continue;
                    }
                    pieces.push(flood_set(i, w, h, &mut in_piece, &mut queue));
                }
            }
            pieces
        } else {
            vec![cells]
        };
        for piece in pieces {
            if piece.len() < config.min_cells.max(1) {
                continue;
            }
            let id = regions.len() as u32 + 1;
            for &i in &piece {
                labels[i] = id;
            }
            regions.push(describe(id, class, &piece, geometry));
        }
    }
    let labels = RegionLabels {
        width: w,
        height: h,
        labels,
    };
    for region in &mut regions {
        region.outline = outline(region, &labels, geometry);
    }
    (regions, labels)
}

/// 8-connected flood fill from `start` over cells where `member` holds.
fn flood(
    start: usize,
    w: usize,
    h: usize,
    seen: &mut [bool],
    queue: &mut VecDeque<usize>,
    member: impl Fn(usize) -> bool,
) -> Vec<usize> {
    let mut cells = Vec::new();
    seen[start] = true;
    queue.push_back(start);
    while let Some(i) = queue.pop_front() {
        cells.push(i);
        for n in neighbours8(i, w, h) {
            if !seen[n] && member(n) {
                seen[n] = true;
                queue.push_back(n);
            }
        }
    }
    cells
}

/// Flood fill over the cells marked in `set`, unmarking them as it goes.
fn flood_set(
    start: usize,
    w: usize,
    h: usize,
    set: &mut [bool],
    queue: &mut VecDeque<usize>,
) -> Vec<usize> {
    let mut cells = Vec::new();
    set[start] = false;
    queue.push_back(start);
    while let Some(i) = queue.pop_front() {
        cells.push(i);
        for n in neighbours8(i, w, h) {
            if set[n] {
                set[n] = false;
                queue.push_back(n);
            }
        }
    }
    cells
}

/// The offsets of a cell's eight neighbours (regions are 8-connected).
pub const NEIGHBOURS_8: [(i64, i64); 8] = [
    (-1, -1),
    (0, -1),
    (1, -1),
    (-1, 0),
    (1, 0),
    (-1, 1),
    (0, 1),
    (1, 1),
];

fn neighbours8(i: usize, w: usize, h: usize) -> impl Iterator<Item = usize> {
    let (x, y) = ((i % w) as i64, (i / w) as i64);
    NEIGHBOURS_8.into_iter().filter_map(move |(dx, dy)| {
        let (nx, ny) = (x + dx, y + dy);
        (nx >= 0 && ny >= 0 && nx < w as i64 && ny < h as i64)
            .then(|| ny as usize * w + nx as usize)
    })
}

fn describe(id: u32, class: SemanticClass, cells: &[usize], g: &Geometry) -> Region {
    let w = g.width;
    let indices: Vec<Index> = cells.iter().map(|&i| Index::new(i % w, i / w)).collect();
    let (mut sx, mut sy) = (0.0, 0.0);
    let (mut min, mut max) = (
        Position::new(f64::INFINITY, f64::INFINITY),
        Position::new(f64::NEG_INFINITY, f64::NEG_INFINITY),
    );
    let half = g.resolution_m / 2.0;
    for &i in &indices {
        let p = g.position_of(i);
        sx += p.x;
        sy += p.y;
        min = Position::new(min.x.min(p.x - half), min.y.min(p.y - half));
        max = Position::new(max.x.max(p.x + half), max.y.max(p.y + half));
    }
    let n = indices.len() as f64;
    Region {
        id,
        class,
        area_m2: n * g.resolution_m * g.resolution_m,
        centroid: Position::new(sx / n, sy / n),
        bbox_min: min,
        bbox_max: max,
        cells: indices,
        outline: Vec::new(),
    }
}

/// The outer boundary of a region: the directed cell-border edges with the region on their left,
/// linked into loops; the loop enclosing the largest area is the outer one (the others are holes).
fn outline(region: &Region, labels: &RegionLabels, g: &Geometry) -> Vec<Position> {
    let inside = |x: i64, y: i64| {
        x >= 0
            && y >= 0
            && (x as usize) < labels.width
            && (y as usize) < labels.height
            && labels.labels[y as usize * labels.width + x as usize] == region.id
    };
    let mut edges: HashMap<(i64, i64), Vec<(i64, i64)>> = HashMap::new();
    for c in &region.cells {
        let (x, y) = (c.x as i64, c.y as i64);
        if !inside(x, y - 1) {
            edges.entry((x, y)).or_default().push((x + 1, y));
        }
        if !inside(x + 1, y) {
            edges.entry((x + 1, y)).or_default().push((x + 1, y + 1));
        }
        if !inside(x, y + 1) {
            edges.entry((x + 1, y + 1)).or_default().push((x, y + 1));
        }
        if !inside(x - 1, y) {
            edges.entry((x, y + 1)).or_default().push((x, y));
        }
    }
    let mut best: Vec<(i64, i64)> = Vec::new();
    let mut best_area = f64::NEG_INFINITY;
    let mut starts: Vec<(i64, i64)> = edges.keys().copied().collect();
    starts.sort_unstable();
    for start in starts {
        while let Some(first) = edges.get_mut(&start).and_then(Vec::pop) {
            let mut ring = vec![start];
            let mut at = first;
            while at != start {
                ring.push(at);
                match edges.get_mut(&at).and_then(Vec::pop) {
                    Some(next) => at = next,
                    None => break,
                }
            }
            let area = shoelace(&ring);
            if area > best_area {
                best_area = area;
                best = ring;
            }
        }
    }
    simplify(&best)
        .into_iter()
        .map(|(x, y)| {
            Position::new(
                (g.origin_cell[0] + x) as f64 * g.resolution_m,
                (g.origin_cell[1] + y) as f64 * g.resolution_m,
            )
        })
        .collect()
}

fn shoelace(ring: &[(i64, i64)]) -> f64 {
    let n = ring.len();
    let twice: i64 = (0..n)
        .map(|i| {
            let (a, b) = (ring[i], ring[(i + 1) % n]);
            a.0 * b.1 - b.0 * a.1
        })
        .sum();
    twice as f64 / 2.0
}

/// Drops vertices that lie on the straight line through their neighbours.
fn simplify(ring: &[(i64, i64)]) -> Vec<(i64, i64)> {
    let n = ring.len();
    if n < 4 {
        return ring.to_vec();
    }
    (0..n)
        .filter(|&i| {
            let (p, c, q) = (ring[(i + n - 1) % n], ring[i], ring[(i + 1) % n]);
            (c.0 - p.0) * (q.1 - c.1) - (c.1 - p.1) * (q.0 - c.0) != 0
        })
        .map(|i| ring[i])
        .collect()
}

/// Down-samples a region into probe candidates: the region's cells are bucketed on a square
/// grid of `spacing_m`, and each bucket offers the cell nearest to the mean of its cells.
pub fn candidate_spots(region: &Region, geometry: &Geometry, spacing_m: f64) -> Vec<Position> {
    let bucket_cells = (spacing_m / geometry.resolution_m).round().max(1.0) as usize;
    let mut buckets: HashMap<(usize, usize), Vec<Index>> = HashMap::new();
    for &c in &region.cells {
        buckets
            .entry((c.x / bucket_cells, c.y / bucket_cells))
            .or_default()
            .push(c);
    }
    let mut keys: Vec<_> = buckets.keys().copied().collect();
    keys.sort_unstable_by_key(|k| (k.1, k.0));
    keys.into_iter()
        .filter_map(|k| {
            let cells = &buckets[&k];
            let n = cells.len() as f64;
            let mx = cells.iter().map(|c| c.x as f64).sum::<f64>() / n;
            let my = cells.iter().map(|c| c.y as f64).sum::<f64>() / n;
            cells
                .iter()
                .min_by(|a, b| {
                    let da = (a.x as f64 - mx).powi(2) + (a.y as f64 - my).powi(2);
                    let db = (b.x as f64 - mx).powi(2) + (b.y as f64 - my).powi(2);
                    da.total_cmp(&db)
                })
                .map(|&c| geometry.position_of(c))
        })
        .collect()
}

/// The candidate nearest to `from`, if any.
pub fn nearest(candidates: &[Position], from: Position) -> Option<Position> {
    candidates
        .iter()
        .copied()
        .min_by(|a, b| a.distance_to(from).total_cmp(&b.distance_to(from)))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Builds a class grid from an ASCII picture: `P` plants, `W` water, `.` nothing. The first
    /// line is the top row (highest y).
    fn grid(picture: &str) -> (Vec<Option<SemanticClass>>, Geometry) {
        let rows: Vec<&str> = picture
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .collect();
        let (w, h) = (rows[0].len(), rows.len());
        let g = Geometry::new(0.1, w, h, Position::new(0.0, 0.0)).unwrap();
        let mut classes = vec![None; w * h];
        for (row, line) in rows.iter().enumerate() {
            let y = h - 1 - row;
            for (x, ch) in line.chars().enumerate() {
                classes[y * w + x] = match ch {
                    'P' => Some(SemanticClass::Plants),
                    'W' => Some(SemanticClass::Water),
                    _ => None,
                };
            }
        }
        (classes, g)
    }

    fn config() -> RegionConfig {
        RegionConfig {
            min_cells: 1,
            max_region_area_m2: 100.0,
            candidate_spacing_m: 0.2,
        }
    }

    /// Renders the labels back as a picture, one digit per region.
    fn picture(labels: &RegionLabels) -> String {
        (0..labels.height)
            .rev()
            .map(|y| {
                (0..labels.width)
                    .map(|x| match labels.labels[y * labels.width + x] {
                        0 => '.',
                        id => char::from_digit(id, 36).unwrap_or('#'),
                    })
                    .collect::<String>()
            })
            .collect::<Vec<_>>()
            .join("\n")
    }

    #[test]
    fn regions_are_connected_per_class() {
        let (classes, g) = grid(
            "
            PP..WW
            P...WW
            ..P...
            PPPWW.
            ",
        );
        let (regions, labels) = cluster(&classes, &g, &config());
        // Diagonal touching joins (8-connectivity); plants and water never join.
        assert_eq!(labels.labels.iter().filter(|&&l| l != 0).count(), 13);
        assert_eq!(regions.len(), 4);
        let water: Vec<_> = regions
            .iter()
            .filter(|r| r.class == SemanticClass::Water)
            .collect();
        assert_eq!(water.len(), 2);
        let big = regions
            .iter()
            .find(|r| r.cells.len() == 4 && r.class == SemanticClass::Plants);
        assert!(
            big.is_some(),
            "the lower plants and the diagonal cell form one region"
        );
        let r = &regions[2];
        assert!((r.area_m2 - 0.03).abs() < 1e-12);
    }

    #[test]
    fn labels_picture() {
        let (classes, g) = grid(
            "
            PP..WW
            P...WW
            ..P...
            PPPWW.
            ",
        );
        let (_, labels) = cluster(&classes, &g, &config());
        // Ids follow the scan order from the lowest row.
        assert_eq!(picture(&labels), "33..44\n3...44\n..1...\n11122.");
    }

    #[test]
    fn outline_and_box_of_an_l_shape() {
        let (classes, g) = grid(
            "
            .....
            .P...
            .PPP.
            .....
            ",
        );
        let (regions, _) = cluster(&classes, &g, &config());
        let r = &regions[0];
        let corners: Vec<(i64, i64)> = r
            .outline
            .iter()
            .map(|p| ((p.x * 10.0).round() as i64, (p.y * 10.0).round() as i64))
            .collect();
        assert_eq!(
            corners,
            vec![(1, 1), (4, 1), (4, 2), (2, 2), (2, 3), (1, 3)]
        );
        assert!((r.bbox_min.x - 0.1).abs() < 1e-12 && (r.bbox_max.y - 0.3).abs() < 1e-12);
        assert!((r.centroid.x - (0.15 + 0.15 + 0.25 + 0.35) / 4.0).abs() < 1e-12);
    }

    #[test]
    fn a_ring_outline_is_its_outer_border() {
        let (classes, g) = grid(
            "
            PPP
            P.P
            PPP
            ",
        );
        let (regions, _) = cluster(&classes, &g, &config());
        assert_eq!(regions.len(), 1);
        assert_eq!(regions[0].outline.len(), 4);
    }

    #[test]
    fn large_regions_are_split_into_tiles() {
        let (classes, g) = grid(&"PPPPPPPPPP\n".repeat(4));
        // Tiles of 0.16 m^2: 4 x 4 cells, so a 10 x 4 strip splits into 3 regions.
        let cfg = RegionConfig {
            max_region_area_m2: 0.16,
            ..config()
        };
        let (regions, labels) = cluster(&classes, &g, &cfg);
        assert_eq!(regions.len(), 3);
        assert_eq!(picture(&labels), "1111222233\n".repeat(4).trim_end());
        let total: usize = regions.iter().map(|r| r.cells.len()).sum();
        assert_eq!(total, 40);
        assert!(regions.iter().all(|r| r.area_m2 <= 0.16 + 1e-12));
    }

    #[test]
    fn specks_below_min_cells_are_ignored() {
        let (classes, g) = grid("P....PP\n.......");
        let cfg = RegionConfig {
            min_cells: 2,
            ..config()
        };
        let (regions, labels) = cluster(&classes, &g, &cfg);
        assert_eq!(regions.len(), 1);
        assert_eq!(labels.at(Index::new(0, 1)), 0);
    }

    #[test]
    fn candidates_cover_the_region_and_the_nearest_is_picked() {
        let (classes, g) = grid(&"PPPPPPPP\n".repeat(4));
        let (regions, _) = cluster(&classes, &g, &config());
        let spots = candidate_spots(&regions[0], &g, 0.2);
        // 2 x 2 cell buckets over 8 x 4 cells.
        assert_eq!(spots.len(), 8);
        for s in &spots {
            assert!(g.index_of(*s).is_some());
        }
        let n = nearest(&spots, Position::new(-1.0, 0.0)).unwrap();
        assert!(n.x < 0.1 && n.y < 0.2, "{n:?}");
        assert_eq!(nearest(&[], Position::default()), None);
    }

    #[test]
    fn probed_cells_are_not_questionable() {
        let g = Geometry::new(0.1, 3, 1, Position::new(0.0, 0.0)).unwrap();
        let mut map = GridMap::new(g, &[PLANTS, COLLAPSIBILITY]).unwrap();
        let p = map.layer_id(PLANTS).unwrap();
        let c = map.layer_id(COLLAPSIBILITY).unwrap();
        for x in 0..3 {
            map.set(p, Index::new(x, 0), 0.9);
        }
        map.set(c, Index::new(1, 0), 0.2);
        let q = questionable_cells(&map, 0.7);
        assert_eq!(
            q,
            vec![
                Some(SemanticClass::Plants),
                None,
                Some(SemanticClass::Plants)
            ]
        );
    }
}
