//! The loaded world: terrain queries answered exactly from the scenario's shapes, and a raster of
//! the visible surface for the camera.
//!
//! Heights are built in layers, following the contract:
//! `base = ground.height_m + heightmap(x, y)`; the winning region (the last one in file order that
//! contains the point, else the ground) adds `height_m + slope + roughness * noise`. Then:
//! - soil, rock: visible surface = support.
//! - plants: support = the soil; visible = the soil + `canopy_m`.
//! - water: visible = the flat water surface (no roughness); support = the bottom `depth_m` below
//!   it (roughness, if given, roughens the bottom).
//! - obstacle: a block whose top is the visible surface and the support; its ground is `base`.
//!
//! Exact queries (`column_at` and friends) are what the outcome checks and the probe use, so that
//! region borders are where the file says. The camera instead marches through [`Raster`], a
//! vertex grid of the visible height (2 cm for worlds up to 6 M vertices) with max-height levels
//! above it for empty-space skipping.

use crate::rng::{mix64, stream};
use crate::scenario::{Scenario, Shape, Surface};

/// Support stiffness of an obstacle: rigid for every purpose here.
pub const OBSTACLE_STIFFNESS_N_PER_M: f64 = 1.0e9;

/// One vertical column of terrain at a point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Column {
    pub surface: Surface,
    /// Index of the winning region in file order; `None` for the ground.
    pub region: Option<usize>,
    /// The ground level: the soil under plants, the water surface, the ground around an obstacle.
    pub ground_m: f64,
    /// What the camera sees: canopy top, water surface, obstacle top, else the ground.
    pub visible_m: f64,
    /// What bears a foot or the probe: the soil, the water's bottom, the obstacle's top.
    pub support_m: f64,
    pub stiffness_n_per_m: f64,
    /// Depth of water above the support (0 off water).
    pub water_depth_m: f64,
}

/// One layer of terrain: the ground (layer 0) or a region (layer `i + 1`).
#[derive(Debug, Clone)]
struct Layer {
    shape: Option<Shape>,
    bounds: ([f64; 2], [f64; 2]),
    surface: Surface,
    height_m: f64,
    stiffness_n_per_m: f64,
    roughness_m: f64,
    slope: Option<([f64; 2], [f64; 2])>,
    canopy_m: f64,
    depth_m: f64,
    color: [u8; 3],
}

/// Smooth value noise of unit standard deviation and correlation length ~0.15 m, from hashed
/// lattice values (no storage, so it costs nothing for a 500 m world).
#[derive(Debug, Clone)]
struct Roughness {
    seed: u64,
    scale: f64,
}

const LATTICE_M: f64 = 0.15;

impl Roughness {
    fn new(seed: u64) -> Self {
        // Interpolated value noise has less variance than its lattice values; this is the mean
        // over a cell of the squared smoothstep weights (per axis, squared for 2-D).
        let n = 1000;
        let per_axis: f64 = (0..n)
            .map(|i| {
                let t = (i as f64 + 0.5) / n as f64;
                let s = t * t * (3.0 - 2.0 * t);
                s * s + (1.0 - s) * (1.0 - s)
            })
            .sum::<f64>()
            / n as f64;
        Roughness {
            seed: mix64(seed ^ stream::ROUGHNESS),
            scale: 1.0 / per_axis,
        }
    }

    /// Uniform in [-sqrt(3), sqrt(3)]: unit variance.
    fn lattice(&self, ix: i64, iy: i64) -> f64 {
        let h = mix64(
            self.seed ^ mix64((ix as u64).wrapping_mul(0x9E37_79B9) ^ (iy as u64).rotate_left(32)),
        );
        ((h >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0) * 3f64.sqrt()
    }

    fn at(&self, x: f64, y: f64) -> f64 {
        let (gx, gy) = (x / LATTICE_M, y / LATTICE_M);
        let (fx, fy) = (gx.floor(), gy.floor());
        let (ix, iy) = (fx as i64, fy as i64);
        let smooth = |t: f64| t * t * (3.0 - 2.0 * t);
        let (sx, sy) = (smooth(gx - fx), smooth(gy - fy));
        let v00 = self.lattice(ix, iy);
        let v10 = self.lattice(ix + 1, iy);
        let v01 = self.lattice(ix, iy + 1);
        let v11 = self.lattice(ix + 1, iy + 1);
        let v = (v00 * (1.0 - sx) + v10 * sx) * (1.0 - sy) + (v01 * (1.0 - sx) + v11 * sx) * sy;
        v * self.scale.sqrt()
    }
}

/// The heightmap resampled bilinearly in world coordinates.
#[derive(Debug, Clone)]
struct Heightmap {
    width: usize,
    height: usize,
    values: Vec<f32>,
    low_m: f64,
    span_m: f64,
}

impl Heightmap {
    fn at(&self, x: f64, y: f64, size_m: [f64; 2]) -> f64 {
        // Pixel (0, 0) sits at (0, size_y) and pixel (w-1, h-1) at (size_x, 0): corner aligned,
        // as Gazebo heightmaps are.
        let u = (x / size_m[0]).clamp(0.0, 1.0) * (self.width - 1) as f64;
        let v = ((size_m[1] - y) / size_m[1]).clamp(0.0, 1.0) * (self.height - 1) as f64;
        let (u0, v0) = (
            (u.floor() as usize).min(self.width - 2),
            (v.floor() as usize).min(self.height - 2),
        );
        let (fu, fv) = (u - u0 as f64, v - v0 as f64);
        let at = |c: usize, r: usize| f64::from(self.values[r * self.width + c]);
        let top = at(u0, v0) * (1.0 - fu) + at(u0 + 1, v0) * fu;
        let bottom = at(u0, v0 + 1) * (1.0 - fu) + at(u0 + 1, v0 + 1) * fu;
        self.low_m + self.span_m * (top * (1.0 - fv) + bottom * fv)
    }
}

/// Max-height level of the raster: cell `(i, j)` covers vertices `i*block..=(i+1)*block`.
#[derive(Debug, Clone)]
pub struct MaxLevel {
    pub block: usize,
    pub nx: usize,
    pub ny: usize,
    pub max_m: Vec<f32>,
}

/// The visible surface sampled on a vertex grid, for the camera.
#[derive(Debug, Clone)]
pub struct Raster {
    pub resolution_m: f64,
    pub nx: usize,
    pub ny: usize,
    /// Visible height per vertex, row-major from `(0, 0)`.
    pub visible_m: Vec<f32>,
    /// Layer per vertex: 0 = ground, `i + 1` = region `i`.
    pub layer: Vec<u16>,
    /// Coarser max-height levels, finest first.
    pub levels: Vec<MaxLevel>,
    /// The highest visible point of the world.
    pub max_visible_m: f32,
}

/// The world of one scenario.
#[derive(Debug, Clone)]
pub struct World {
    size_m: [f64; 2],
    base_height_m: f64,
    layers: Vec<Layer>,
    roughness: Roughness,
    heightmap: Option<Heightmap>,
    raster: Raster,
}

impl World {
    /// Builds the world of a validated scenario with the given seed (the scenario's, or an
    /// override).
    pub fn new(scenario: &Scenario, seed: u64) -> World {
        let g = &scenario.ground;
        let mut layers = vec![Layer {
            shape: None,
            bounds: ([0.0, 0.0], scenario.size_m),
            surface: g.surface,
            height_m: 0.0,
            stiffness_n_per_m: g.stiffness_n_per_m,
            roughness_m: g.roughness_m,
            slope: None,
            canopy_m: g.canopy_m,
            depth_m: g.depth_m,
            color: g.color,
        }];
        for r in &scenario.regions {
            layers.push(Layer {
                shape: Some(r.shape.clone()),
                bounds: r.shape.bounds(),
                surface: r.surface,
                height_m: r.height_m,
                stiffness_n_per_m: r.stiffness_n_per_m,
                roughness_m: r.roughness_m,
                slope: r.slope_gradient.map(|grad| (r.shape.slope_origin(), grad)),
                canopy_m: r.canopy_m,
                depth_m: r.depth_m,
                color: r.color,
            });
        }
        let heightmap = g.heightmap.as_ref().map(|h| Heightmap {
            width: h.image.width,
            height: h.image.height,
            values: h.image.values.clone(),
            low_m: h.height_range_m[0],
            span_m: h.height_range_m[1] - h.height_range_m[0],
        });
        let mut world = World {
            size_m: scenario.size_m,
            base_height_m: g.height_m,
            layers,
            roughness: Roughness::new(seed),
            heightmap,
            raster: Raster {
                resolution_m: 1.0,
                nx: 0,
                ny: 0,
                visible_m: vec![],
                layer: vec![],
                levels: vec![],
                max_visible_m: 0.0,
            },
        };
        world.raster = world.build_raster();
        world
    }

    pub fn size_m(&self) -> [f64; 2] {
        self.size_m
    }

    pub fn contains(&self, x: f64, y: f64) -> bool {
        x >= 0.0 && x <= self.size_m[0] && y >= 0.0 && y <= self.size_m[1]
    }

    pub fn raster(&self) -> &Raster {
        &self.raster
    }

    /// The rendered colour of a layer (0 = ground, `i + 1` = region `i`).
    pub fn layer_color(&self, layer: usize) -> [u8; 3] {
        self.layers.get(layer).map_or([0, 0, 0], |l| l.color)
    }

    pub fn layer_surface(&self, layer: usize) -> Surface {
        self.layers.get(layer).map_or(Surface::Soil, |l| l.surface)
    }

    pub fn layer_count(&self) -> usize {
        self.layers.len()
    }

    /// The layer that wins at a point: the last region containing it, else the ground.
    fn layer_at(&self, x: f64, y: f64) -> usize {
        let p = [x, y];
        for (i, l) in self.layers.iter().enumerate().skip(1).rev() {
            let (lo, hi) = l.bounds;
            let in_bounds = x >= lo[0] && x <= hi[0] && y >= lo[1] && y <= hi[1];
            if in_bounds && l.shape.as_ref().is_some_and(|s| s.contains(p)) {
                return i;
            }
        }
        0
    }

    fn base_at(&self, x: f64, y: f64) -> f64 {
        self.base_height_m
            + self
                .heightmap
                .as_ref()
                .map_or(0.0, |h| h.at(x, y, self.size_m))
    }

    fn column_of_layer(&self, x: f64, y: f64, layer: usize) -> Column {
        let l = &self.layers[layer];
        let base = self.base_at(x, y);
        let slope = l
            .slope
            .map_or(0.0, |(o, g)| g[0] * (x - o[0]) + g[1] * (y - o[1]));
        let level = base + l.height_m + slope;
        let rough = if l.roughness_m > 0.0 {
            l.roughness_m * self.roughness.at(x, y)
        } else {
            0.0
        };
        let region = (layer > 0).then(|| layer - 1);
        let stiffness = l.stiffness_n_per_m;
        let column = |ground_m, visible_m, support_m, stiffness_n_per_m, water_depth_m| Column {
            surface: l.surface,
            region,
            ground_m,
            visible_m,
            support_m,
            stiffness_n_per_m,
            water_depth_m,
        };
        match l.surface {
            Surface::Soil | Surface::Rock => {
                column(level + rough, level + rough, level + rough, stiffness, 0.0)
            }
            Surface::Plants => column(
                level + rough,
                level + rough + l.canopy_m,
                level + rough,
                stiffness,
                0.0,
            ),
            Surface::Water => {
                // Roughness roughens the bottom, never lifting it above the surface.
                let depth = (l.depth_m - rough).max(0.0);
                column(level, level, level - depth, stiffness, depth)
            }
            Surface::Obstacle => column(
                base,
                level + rough,
                level + rough,
                OBSTACLE_STIFFNESS_N_PER_M,
                0.0,
            ),
        }
    }

    /// Everything about the terrain at a point. Outside the world the ground continues.
    pub fn column_at(&self, x: f64, y: f64) -> Column {
        self.column_of_layer(x, y, self.layer_at(x, y))
    }

    pub fn surface_at(&self, x: f64, y: f64) -> Surface {
        self.layers[self.layer_at(x, y)].surface
    }

    pub fn visible_height_at(&self, x: f64, y: f64) -> f64 {
        self.column_at(x, y).visible_m
    }

    pub fn ground_height_at(&self, x: f64, y: f64) -> f64 {
        self.column_at(x, y).ground_m
    }

    /// `(height, stiffness)` of what bears a foot or the probe.
    pub fn support_at(&self, x: f64, y: f64) -> (f64, f64) {
        let c = self.column_at(x, y);
        (c.support_m, c.stiffness_n_per_m)
    }

    pub fn water_depth_at(&self, x: f64, y: f64) -> f64 {
        self.column_at(x, y).water_depth_m
    }

    /// Whether any obstacle region's bounds meet the box `[lo, hi]` (a cheap pre-filter for the
    /// body's collision check).
    pub fn obstacles_near(&self, lo: [f64; 2], hi: [f64; 2]) -> bool {
        self.layers.iter().skip(1).any(|l| {
            l.surface == Surface::Obstacle
                && l.bounds.0[0] <= hi[0]
                && l.bounds.1[0] >= lo[0]
                && l.bounds.0[1] <= hi[1]
                && l.bounds.1[1] >= lo[1]
        })
    }

    fn build_raster(&self) -> Raster {
        let [sx, sy] = self.size_m;
        // 2 cm, coarser only when the world would need more than 6 M vertices.
        let resolution_m = (sx * sy / 6.0e6).sqrt().max(0.02);
        let nx = (sx / resolution_m).ceil() as usize + 1;
        let ny = (sy / resolution_m).ceil() as usize + 1;
        let mut layer = vec![0u16; nx * ny];
        // Paint regions in file order over their bounds: later ones win, as in `layer_at`.
        for (k, l) in self.layers.iter().enumerate().skip(1) {
            let Some(shape) = &l.shape else { continue };
            let (lo, hi) = l.bounds;
            let i0 = ((lo[0] / resolution_m).floor().max(0.0) as usize).min(nx - 1);
            let i1 = ((hi[0] / resolution_m).ceil().max(0.0) as usize).min(nx - 1);
            let j0 = ((lo[1] / resolution_m).floor().max(0.0) as usize).min(ny - 1);
            let j1 = ((hi[1] / resolution_m).ceil().max(0.0) as usize).min(ny - 1);
            for j in j0..=j1 {
                for i in i0..=i1 {
                    if shape.contains([i as f64 * resolution_m, j as f64 * resolution_m]) {
                        layer[j * nx + i] = k as u16;
                    }
                }
            }
        }
        let mut visible_m = vec![0f32; nx * ny];
        for j in 0..ny {
            for i in 0..nx {
                let (x, y) = (i as f64 * resolution_m, j as f64 * resolution_m);
                visible_m[j * nx + i] = self
                    .column_of_layer(x, y, layer[j * nx + i] as usize)
                    .visible_m as f32;
            }
        }
        let mut levels: Vec<MaxLevel> = Vec::new();
        // Blocks of 4, 16, 64 and 256 vertices (8 cm, 32 cm, 1.28 m, 5.12 m at 2 cm).
        for _ in 0..4 {
            let level = match levels.last() {
                None => {
                    let block = 4;
                    let (lnx, lny) = ((nx - 1).div_ceil(block), (ny - 1).div_ceil(block));
                    let mut max_m = vec![f32::NEG_INFINITY; lnx * lny];
                    for cj in 0..lny {
                        for ci in 0..lnx {
                            let mut m = f32::NEG_INFINITY;
                            for j in cj * block..=((cj + 1) * block).min(ny - 1) {
                                for i in ci * block..=((ci + 1) * block).min(nx - 1) {
                                    m = m.max(visible_m[j * nx + i]);
                                }
                            }
                            max_m[cj * lnx + ci] = m;
                        }
                    }
                    MaxLevel {
                        block,
                        nx: lnx,
                        ny: lny,
                        max_m,
                    }
                }
                Some(prev) => {
                    let block = prev.block * 4;
                    let (lnx, lny) = (prev.nx.div_ceil(4), prev.ny.div_ceil(4));
                    let mut max_m = vec![f32::NEG_INFINITY; lnx * lny];
                    for cj in 0..lny {
                        for ci in 0..lnx {
                            let mut m = f32::NEG_INFINITY;
                            for j in cj * 4..((cj + 1) * 4).min(prev.ny) {
                                for i in ci * 4..((ci + 1) * 4).min(prev.nx) {
                                    m = m.max(prev.max_m[j * prev.nx + i]);
                                }
                            }
                            max_m[cj * lnx + ci] = m;
                        }
                    }
                    MaxLevel {
                        block,
                        nx: lnx,
                        ny: lny,
                        max_m,
                    }
                }
            };
            levels.push(level);
        }
        let max_visible_m = visible_m.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        Raster {
            resolution_m,
            nx,
            ny,
            visible_m,
            layer,
            levels,
            max_visible_m,
        }
    }
}

/// A reproducible random point set for tests.
#[cfg(test)]
fn sample_points(seed: u64, n: usize, size_m: [f64; 2]) -> Vec<[f64; 2]> {
    let mut rng = crate::rng::Rng::new(seed);
    (0..n)
        .map(|_| [rng.uniform() * size_m[0], rng.uniform() * size_m[1]])
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn world(text: &str) -> World {
        let s = Scenario::from_toml_str(text, Path::new("t.toml"), Path::new(".")).unwrap();
        World::new(&s, s.seed)
    }

    const HEAD: &str =
        "name = \"t\"\nsize_m = [4.0, 4.0]\n[robot]\nstart_m = [0.5, 0.5]\ngoal_m = [3.5, 3.5]\n";

    #[test]
    fn layers_and_later_regions_win() {
        let w = world(&format!(
            "{HEAD}[[region]]\nname = \"a\"\nshape = {{ rect = {{ min_m = [1.0, 1.0], max_m = [3.0, 3.0] }} }}\nsurface = \"water\"\ndepth_m = 0.4\n\
             [[region]]\nname = \"b\"\nshape = {{ circle = {{ center_m = [2.0, 2.0], radius_m = 0.5 }} }}\nsurface = \"plants\"\nstiffness_n_per_m = 0\ncanopy_m = 0.25\n"
        ));
        assert_eq!(w.surface_at(0.5, 0.5), Surface::Soil);
        assert_eq!(w.support_at(0.5, 0.5), (0.0, 5000.0));
        let c = w.column_at(1.2, 1.2);
        assert_eq!(c.surface, Surface::Water);
        assert!((c.water_depth_m - 0.4).abs() < 1e-12 && (c.support_m + 0.4).abs() < 1e-12);
        let c = w.column_at(2.0, 2.0);
        assert_eq!((c.surface, c.stiffness_n_per_m), (Surface::Plants, 0.0));
        assert!((c.visible_m - 0.25).abs() < 1e-12);
        // Borders belong to the region.
        assert_eq!(w.surface_at(1.0, 2.0), Surface::Water);
        assert_eq!(w.surface_at(0.999, 2.0), Surface::Soil);
    }

    #[test]
    fn slopes_start_at_the_first_vertex_and_roughness_has_its_std() {
        let w = world(&format!(
            "{HEAD}[ground]\nroughness_m = 0.05\n[[region]]\nname = \"ramp\"\nshape = {{ polygon = {{ points_m = [[1.0, 1.0], [3.0, 1.0], [3.0, 3.0]] }} }}\nsurface = \"soil\"\nslope = {{ gradient = [0.5, 0.0] }}\n"
        ));
        assert!((w.ground_height_at(1.0, 1.0)).abs() < 1e-12);
        assert!((w.ground_height_at(3.0, 1.5) - 1.0).abs() < 1e-12);
        let pts = sample_points(3, 4000, [4.0, 4.0]);
        let hs: Vec<f64> = pts
            .iter()
            .filter(|p| {
                w.surface_at(p[0], p[1]) == Surface::Soil
                    && w.column_at(p[0], p[1]).region.is_none()
            })
            .map(|p| w.ground_height_at(p[0], p[1]))
            .collect();
        let mean = hs.iter().sum::<f64>() / hs.len() as f64;
        let std = (hs.iter().map(|h| (h - mean).powi(2)).sum::<f64>() / hs.len() as f64).sqrt();
        assert!((std - 0.05).abs() < 0.012, "std {std}");
    }

    #[test]
    fn raster_matches_exact_queries_at_vertices() {
        let w = world(&format!(
            "{HEAD}[[region]]\nname = \"box\"\nshape = {{ rect = {{ min_m = [2.0, 2.0], max_m = [2.5, 2.5] }} }}\nsurface = \"obstacle\"\nheight_m = 0.7\n"
        ));
        let r = w.raster();
        let i = (2.2 / r.resolution_m).round() as usize;
        let v = r.visible_m[i * r.nx + i];
        assert!((f64::from(v) - 0.7).abs() < 1e-6);
        assert!(
            r.levels
                .iter()
                .all(|l| l.max_m.iter().any(|m| (*m - 0.7).abs() < 1e-6))
        );
    }
}
