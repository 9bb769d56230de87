//! A cost-to-go field over the constraint map: the cheapest cost from every cell to a set of
//! seed cells (each with a cost of its own), by a multi-source Dijkstra over 8-connected cells.
//!
//! Seeded along the base station's path with the path's remaining length at each point, it is
//! the guidance of the local planner: the global path's cost-to-go, extended to every cell of the
//! local map and routed around what the local map knows and the global map does not yet. Seeded
//! on a ring around a probe spot, it leads to a pose from which the arm reaches the spot.
//!
//! The field's cells are the centres a disc of `min_clearance_m` can take; it ignores heading,
//! so it is a lower bound of what the local planner pays (up to the planner's own penalties),
//! which makes it its heuristic.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use super::constraints::ConstraintMap;

#[derive(Clone, Copy, Debug, PartialEq)]
struct Entry {
    cost: f32,
    cell: u32,
}

impl Eq for Entry {}

impl Ord for Entry {
    fn cmp(&self, other: &Self) -> Ordering {
        other
            .cost
            .total_cmp(&self.cost)
            .then_with(|| other.cell.cmp(&self.cell))
    }
}

impl PartialOrd for Entry {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

/// Cost to go per cell (logical row-major over the constraint map's geometry); infinite where
/// no seed can be reached.
#[derive(Clone, Debug, Default)]
pub struct CostField {
    width: usize,
    height: usize,
    resolution_m: f64,
    origin_m: [f64; 2],
    values: Vec<f32>,
    heap: Vec<Entry>,
}

impl CostField {
    /// Builds the field from `seeds` (logical cell index, cost at the seed) over the cells whose
    /// clearance is at least `min_clearance_m`.
    pub fn build(&mut self, map: &ConstraintMap, seeds: &[(usize, f32)], min_clearance_m: f64) {
        let g = map.geometry();
        let (w, h) = (g.width, g.height);
        self.width = w;
        self.height = h;
        self.resolution_m = g.resolution_m;
        let o = g.origin();
        self.origin_m = [o.x, o.y];
        self.values.clear();
        self.values.resize(w * h, f32::INFINITY);
        let passable =
            |i: usize| map.factor(i).is_finite() && map.clearance_m(i) >= min_clearance_m;
        let mut heap = BinaryHeap::from(std::mem::take(&mut self.heap));
        heap.clear();
        for &(cell, cost) in seeds {
            if cell < w * h && passable(cell) && cost < self.values[cell] {
                self.values[cell] = cost;
                heap.push(Entry {
                    cost,
                    cell: cell as u32,
                });
            }
        }
        let res = g.resolution_m as f32;
        let diag = res * std::f32::consts::SQRT_2;
        while let Some(Entry { cost, cell }) = heap.pop() {
            let i = cell as usize;
            if cost > self.values[i] {
                continue;
            }
            let (x, y) = ((i % w) as i64, (i / w) as i64);
            let fi = map.factor(i);
            for (dx, dy) in [
                (1, 0),
                (-1, 0),
                (0, 1),
                (0, -1),
                (1, 1),
                (1, -1),
                (-1, 1),
                (-1, -1),
            ] {
                let (nx, ny) = (x + dx, y + dy);
                if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                    continue;
                }
                let j = ny as usize * w + nx as usize;
                if !passable(j) {
                    continue;
                }
                let step = if dx != 0 && dy != 0 {
                    // No corner cutting: both cells beside the diagonal must be passable.
                    let a = y as usize * w + nx as usize;
                    let b = ny as usize * w + x as usize;
                    if !passable(a) || !passable(b) {
                        continue;
                    }
                    diag
                } else {
                    res
                };
                let next = cost + step * (fi + map.factor(j)) / 2.0;
                if next < self.values[j] {
                    self.values[j] = next;
                    heap.push(Entry {
                        cost: next,
                        cell: j as u32,
                    });
                }
            }
        }
        self.heap = heap.into_vec();
    }

    /// The cost to go at a world point (infinite off the map or where no seed is reached).
    pub fn at(&self, x_m: f64, y_m: f64) -> f32 {
        let fx = ((x_m - self.origin_m[0]) / self.resolution_m).floor();
        let fy = ((y_m - self.origin_m[1]) / self.resolution_m).floor();
        if fx < 0.0 || fy < 0.0 || fx >= self.width as f64 || fy >= self.height as f64 {
            return f32::INFINITY;
        }
        self.values[fy as usize * self.width + fx as usize]
    }

    /// The cost to go of cell `i` (logical row-major).
    pub fn at_cell(&self, i: usize) -> f32 {
        self.values.get(i).copied().unwrap_or(f32::INFINITY)
    }

    pub fn is_empty(&self) -> bool {
        self.values.iter().all(|v| v.is_infinite())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::constraints::tests::free_map;

    #[test]
    fn the_field_routes_around_walls_and_starts_at_the_seeds_costs() {
        // A wall across x = 1 m with a gap at the top.
        let m = free_map(60, 40, |x, y| x == 20 && y < 30);
        let mut f = CostField::default();
        let seed = m.geometry().linear(terrain::grid_map::Index::new(50, 5));
        f.build(&m, &[(seed, 2.0)], 0.0);
        assert_eq!(f.at(2.525, 0.275), 2.0);
        // From the other side of the wall, the way leads over the gap: well over the straight 2 m.
        let around = f.at(0.525, 0.275);
        assert!(around > 2.0 + 3.0, "{around}");
        // The wall itself is unreachable.
        assert!(f.at(1.025, 0.275).is_infinite());
    }
}
