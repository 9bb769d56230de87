//! The simulated RGB-D camera: one ray per pixel, marched through the world's visible-surface
//! raster with max-height levels for empty-space skipping, then the contract's sensor model.
//!
//! Ray marching: a ray descends the hierarchy (1.28 m, 32 cm, 8 cm blocks, then 2 cm cells) only
//! where its lowest point inside a block is at or below the block's maximum height, and climbs
//! back as soon as it leaves the parent block. Inside a 2 cm cell the surface is bilinear in the
//! vertex heights; the hit is the linear crossing between the cell's entry and exit, which is
//! exact on planes and ramps.
//!
//! Sensor model: depth is the camera-z of the hit with noise of std-dev `0.01 * z^2`, no return
//! outside `min_depth_m..max_depth_m`, and about 30 % of returns missing on water; colour is the
//! surface's (or the region's) colour, shaded by the surface normal, with noise of std-dev 8 per
//! channel. Noise comes from a stream derived from `(seed, frame seq)`, so a frame is bit-for-bit
//! the same for the same scenario, seed and pose.

use hardware::{CameraIntrinsics, CameraMount, RgbdFrame, RigidTransform};

use crate::rng::{NormalTable, Rng, stream};
use crate::scenario::{CameraSpec, Surface};
use crate::world::{Raster, World};

/// Colour of rays that meet nothing.
pub const SKY_COLOR: [u8; 3] = [176, 202, 228];

/// Safety margin of the row hint (see `render`): 1 cm plus 0.5 % of the distance.
const HINT_MARGIN_M: f32 = 0.01;
const HINT_MARGIN_FRACTION: f32 = 0.005;

/// Rays march this many times the depth range, so that far terrain still shows in colour.
const COLOR_RANGE_FACTOR: f64 = 2.0;

/// A ray's first meeting with the visible surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Distance along the (unit) ray, metres.
    pub t_m: f32,
    /// Layer of the surface (0 = ground, `i + 1` = region `i`).
    pub layer: u16,
    /// Surface gradient `[dz/dx, dz/dy]` at the hit (the normal is `(-gx, -gy, 1)` normalised;
    /// kept unnormalised because most hits are on flat ground, where shading needs no root).
    pub gradient: [f32; 2],
}

/// The camera model of one scenario.
pub struct CameraModel {
    pub spec: CameraSpec,
    pub intrinsics: CameraIntrinsics,
    pub mount: CameraMount,
    /// Unit ray per pixel in the optical frame, and its z (to turn range into depth).
    rays: Vec<[f32; 3]>,
    normals: NormalTable,
}

impl CameraModel {
    /// `body_height_m` is the standing height of the body centre, so that the mount sits
    /// `mount_height_m` above flat ground.
    pub fn new(spec: &CameraSpec, body_height_m: f64) -> Self {
        let intrinsics = CameraIntrinsics::from_fov(
            spec.width,
            spec.height,
            spec.hfov_rad,
            spec.vfov_rad,
            spec.min_depth_m,
            spec.max_depth_m,
        );
        let mount = CameraMount::pitched_down(
            [
                spec.mount_forward_m,
                0.0,
                spec.mount_height_m - body_height_m,
            ],
            spec.pitch_down_rad,
        );
        let mut rays = Vec::with_capacity(intrinsics.pixel_count());
        for v in 0..intrinsics.height {
            for u in 0..intrinsics.width {
                let d = intrinsics.deproject(f64::from(u), f64::from(v), 1.0);
                let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                rays.push([(d[0] / n) as f32, (d[1] / n) as f32, (d[2] / n) as f32]);
            }
        }
        CameraModel {
            spec: spec.clone(),
            intrinsics,
            mount,
            rays,
            normals: NormalTable::new(),
        }
    }

    /// Renders one frame from the camera pose `world_from_camera`.
    pub fn render(
        &self,
        world: &World,
        world_from_camera: &RigidTransform,
        seed: u64,
        seq: u64,
        stamp_s: f64,
    ) -> RgbdFrame {
        self.render_with::<true>(world, world_from_camera, seed, seq, stamp_s)
    }

    /// `HINTED = false` marches every ray from the camera (the reference the column hint is
    /// tested against).
    fn render_with<const HINTED: bool>(
        &self,
        world: &World,
        world_from_camera: &RigidTransform,
        seed: u64,
        seq: u64,
        stamp_s: f64,
    ) -> RgbdFrame {
        let raster = world.raster();
        let origin = world_from_camera.translation_m.map(|c| c as f32);
        let r = world_from_camera.rotation.map(|row| row.map(|c| c as f32));
        let t_max = (self.spec.max_depth_m * COLOR_RANGE_FACTOR) as f32;
        let noise_k = self.spec.depth_noise_per_m as f32;
        let color_noise = self.spec.color_noise as f32;
        let (min_d, max_d) = (self.spec.min_depth_m as f32, self.spec.max_depth_m as f32);
        let dropout = self.spec.water_dropout;
        let inv_res = (1.0 / raster.resolution_m) as f32;
        // Per-layer colour and whether it is water, looked up per pixel.
        let layer_color: Vec<[f32; 3]> = (0..world.layer_count())
            .map(|l| world.layer_color(l).map(f32::from))
            .collect();
        let layer_water: Vec<bool> = (0..world.layer_count())
            .map(|l| world.layer_surface(l) == Surface::Water)
            .collect();
        // Light from the south-west, high up.
        let light = normalize([-0.3, -0.4, 0.87]);

        // Rows bottom-up: a ray sees farther than the rays of the row below (for any roll short
        // of 90 degrees), so it cannot meet anything before the horizontal distance where they
        // hit. Within a column the rays' azimuth drifts by less than one column per row, so the
        // hint is the nearest of the three lower neighbours' hits, less a margin; a feature
        // thinner than a pixel and the 2 cm raster could slip through. This turns a full march
        // per ray into a few cells from where the hit is expected.
        let (w, h) = (
            self.intrinsics.width as usize,
            self.intrinsics.height as usize,
        );
        // Horizontal hit distance per column in the row below (0 = no hint: march in full).
        // Two fixed bands of columns, rendered on two threads; each band's hint never crosses
        // into the other, so the frame is the same whichever runs first (or if one thread does
        // both).
        let split = w / 2;
        let band_fn = |band: u64, u0: usize, u1: usize| {
            let bw = u1 - u0;
            let mut depth_m = vec![f32::NAN; bw * h];
            let mut rgb = vec![[0u8; 3]; bw * h];
            // Horizontal hit distance per column in the row below (0 = no hint: march in full).
            let mut below_h_m = vec![0.0f32; bw];
            let mut this_h_m = vec![0.0f32; bw];
            for v in (0..h).rev() {
                // One random stream per row of the band: the draws do not depend on how the bands
                // are scheduled.
                let mut rng =
                    Rng::derive(seed, stream::CAMERA, (seq << 16) ^ ((v as u64) << 1) ^ band);
                for u in u0..u1 {
                    let i = v * w + u;
                    let j = (v * bw) + (u - u0);
                    let k = u - u0;
                    let hint_h_m = below_h_m[k]
                        .fmin(below_h_m[k.saturating_sub(1)])
                        .fmin(below_h_m[(k + 1).min(bw - 1)]);
                    let ray = &self.rays[i];
                    let d = [
                        r[0][0] * ray[0] + r[0][1] * ray[1] + r[0][2] * ray[2],
                        r[1][0] * ray[0] + r[1][1] * ray[1] + r[1][2] * ray[2],
                        r[2][0] * ray[0] + r[2][1] * ray[1] + r[2][2] * ray[2],
                    ];
                    let g = self.normals.five(rng.next_u64());
                    let d_h = (d[0] * d[0] + d[1] * d[1]).sqrt();
                    let start_t = if HINTED && d_h > 1e-6 {
                        hint_h_m / d_h
                    } else {
                        0.0
                    };
                    // A hinted ray walks the fine cells straight away (no clipping or hierarchy
                    // set-up: the hint lies inside the raster), falling back to the full march only
                    // if it finds nothing within a few cells.
                    let hit = if start_t > 0.0 {
                        let inv_dg = [
                            if d[0] != 0.0 {
                                1.0 / (d[0] * inv_res)
                            } else {
                                f32::INFINITY
                            },
                            if d[1] != 0.0 {
                                1.0 / (d[1] * inv_res)
                            } else {
                                f32::INFINITY
                            },
                        ];
                        match fine_march(
                            raster,
                            origin,
                            d,
                            inv_dg,
                            start_t,
                            t_max,
                            FINE_MARCH_CELLS,
                        ) {
                            FineMarch::Hit(hit) => Some(hit),
                            FineMarch::Left => None,
                            FineMarch::Continue(t) => cast_from(raster, origin, d, t_max, t),
                        }
                    } else {
                        cast_from(raster, origin, d, t_max, 0.0)
                    };
                    let base = match hit {
                        None => {
                            this_h_m[k] = 0.0;
                            SKY_COLOR.map(f32::from)
                        }
                        Some(hit) => {
                            let hit_h = d_h * hit.t_m;
                            this_h_m[k] =
                                (hit_h * (1.0 - HINT_MARGIN_FRACTION) - HINT_MARGIN_M).fmax(0.0);
                            let z = hit.t_m * ray[2];
                            let layer = hit.layer as usize;
                            let water = layer_water.get(layer).copied().unwrap_or(false);
                            let dropped = water && rng.uniform() < dropout;
                            if z >= min_d && z <= max_d && !dropped {
                                let noisy = z + noise_k * z * z * g[0];
                                depth_m[j] = noisy.fmax(0.0);
                            }
                            let [gx, gy] = hit.gradient;
                            let lambert = if gx == 0.0 && gy == 0.0 {
                                light[2]
                            } else {
                                ((light[2] - gx * light[0] - gy * light[1])
                                    / (1.0 + gx * gx + gy * gy).sqrt())
                                .fmax(0.0)
                            };
                            let shade = 0.55 + 0.5 * lambert;
                            layer_color
                                .get(layer)
                                .copied()
                                .unwrap_or([0.0; 3])
                                .map(|c| c * shade)
                        }
                    };
                    // Round half up by truncation after the clamp (cheaper than `round`, same result
                    // for the non-negative values here).
                    let channel = |c: f32| (c.fmax(0.0).fmin(255.0) + 0.5) as u8;
                    rgb[j] = [
                        channel(base[0] + color_noise * g[1]),
                        channel(base[1] + color_noise * g[2]),
                        channel(base[2] + color_noise * g[3]),
                    ];
                }
                std::mem::swap(&mut below_h_m, &mut this_h_m);
            }
            (depth_m, rgb)
        };
        let ((d0, c0), (d1, c1)) = std::thread::scope(|scope| {
            let right = scope.spawn(|| band_fn(1, split, w));
            let left = band_fn(0, 0, split);
            (
                left,
                right
                    .join()
                    .unwrap_or_else(|e| std::panic::resume_unwind(e)),
            )
        });
        let n = w * h;
        let mut depth_m = Vec::with_capacity(n);
        let mut rgb = Vec::with_capacity(n);
        for v in 0..h {
            let (a, b) = (v * split, v * (w - split));
            depth_m.extend_from_slice(&d0[a..a + split]);
            depth_m.extend_from_slice(&d1[b..b + w - split]);
            rgb.extend_from_slice(&c0[a..a + split]);
            rgb.extend_from_slice(&c1[b..b + w - split]);
        }
        RgbdFrame {
            seq,
            stamp_s,
            intrinsics: self.intrinsics,
            depth_m,
            rgb,
        }
    }
}

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn normalize(v: [f32; 3]) -> [f32; 3] {
    let n = dot(v, v).sqrt();
    [v[0] / n, v[1] / n, v[2] / n]
}

/// Height at vertex `(i, j)`.
#[inline]
fn h(r: &Raster, i: usize, j: usize) -> f32 {
    r.visible_m[j * r.nx + i]
}

/// Float min/max/clamp as plain comparisons: the marcher's values are never NaN, and `f32::max`
/// and friends spend four instructions each on NaN handling in the innermost loop.
trait FastOrd: Sized {
    fn fmin(self, other: Self) -> Self;
    fn fmax(self, other: Self) -> Self;
    fn clamp01(self) -> Self;
}

impl FastOrd for f32 {
    #[inline(always)]
    fn fmin(self, other: f32) -> f32 {
        if self < other { self } else { other }
    }
    #[inline(always)]
    fn fmax(self, other: f32) -> f32 {
        if self > other { self } else { other }
    }
    #[inline(always)]
    fn clamp01(self) -> f32 {
        self.fmax(0.0).fmin(1.0)
    }
}

/// One level of the hierarchy, flattened for the marcher's inner loop.
#[derive(Clone, Copy)]
struct LevelView<'a> {
    block: f32,
    /// `block == 1 << shift` (blocks are powers of 4), for integer block indices without division.
    shift: u32,
    nx: usize,
    ny: usize,
    max_m: &'a [f32],
}

/// Marches a unit ray (world frame, metres) through the raster up to `t_max_m`.
pub fn cast(r: &Raster, o: [f32; 3], d: [f32; 3], t_max_m: f32) -> Option<Hit> {
    cast_from(r, o, d, t_max_m, 0.0)
}

/// As [`cast`], from `start_t_m` along the ray on: the caller vouches that the ray meets
/// nothing nearer (see [`CameraModel::render`]). The march then starts at the finest level, right
/// where the hit is expected, and climbs the hierarchy as soon as it leaves a block.
pub fn cast_from(
    r: &Raster,
    o: [f32; 3],
    d: [f32; 3],
    t_max_m: f32,
    start_t_m: f32,
) -> Option<Hit> {
    if r.nx < 2 || r.ny < 2 {
        return None;
    }
    let inv_res = (1.0 / r.resolution_m) as f32;
    // Horizontal position in grid units (vertex spacing 1), per metre of ray.
    let (ogx, ogy) = (o[0] * inv_res, o[1] * inv_res);
    let (dgx, dgy) = (d[0] * inv_res, d[1] * inv_res);
    let (gx_max, gy_max) = ((r.nx - 1) as f32, (r.ny - 1) as f32);

    // Clip the ray to the raster's extent.
    let mut t0 = 0.0f32;
    let mut t1 = t_max_m;
    let inv_dgx = if dgx != 0.0 { 1.0 / dgx } else { f32::INFINITY };
    let inv_dgy = if dgy != 0.0 { 1.0 / dgy } else { f32::INFINITY };
    for (og, dg, inv, gmax) in [(ogx, dgx, inv_dgx, gx_max), (ogy, dgy, inv_dgy, gy_max)] {
        if dg.abs() < 1e-12 {
            if og < 0.0 || og > gmax {
                return None;
            }
        } else {
            let (ta, tb) = (-og * inv, (gmax - og) * inv);
            t0 = t0.fmax(ta.fmin(tb));
            t1 = t1.fmin(ta.fmax(tb));
        }
    }
    // Nothing can be hit while the ray is above the highest point of the world.
    let top_m = r.max_visible_m;
    if o[2] + d[2] * t0 > top_m {
        if d[2] >= 0.0 {
            return None;
        }
        t0 = t0.fmax((top_m - o[2]) / d[2]);
    }
    let mut start_level_fine = false;
    if start_t_m > t0 {
        t0 = start_t_m;
        start_level_fine = true;
    }
    if t0 > t1 {
        return None;
    }

    if start_level_fine {
        match fine_march(r, o, d, [inv_dgx, inv_dgy], t0, t1, FINE_MARCH_CELLS) {
            FineMarch::Hit(hit) => return Some(hit),
            FineMarch::Left => return None,
            FineMarch::Continue(t) => t0 = t,
        }
    }
    let (views, top) = level_views(r);
    let inv_dgx = if dgx != 0.0 { 1.0 / dgx } else { f32::INFINITY };
    let inv_dgy = if dgy != 0.0 { 1.0 / dgy } else { f32::INFINITY };
    let (step_x, step_y) = (usize::from(dgx > 0.0), usize::from(dgy > 0.0));
    // Nudge past a cell's exit so that the next cell is entered.
    const NUDGE_M: f32 = 1e-4;

    let mut t = t0;
    let mut level = if start_level_fine { 0 } else { top };
    while t <= t1 {
        let (gx, gy) = ((ogx + dgx * t).fmax(0.0), (ogy + dgy * t).fmax(0.0));
        let v = &views[level];
        // Truncation is floor for the non-negative grid coordinates (and avoids a libm call).
        let ix = ((gx as usize) >> v.shift).min(v.nx - 1);
        let iy = ((gy as usize) >> v.shift).min(v.ny - 1);
        let tx = if dgx != 0.0 {
            ((ix + step_x) as f32 * v.block - ogx) * inv_dgx
        } else {
            f32::INFINITY
        };
        let ty = if dgy != 0.0 {
            ((iy + step_y) as f32 * v.block - ogy) * inv_dgy
        } else {
            f32::INFINITY
        };
        let t_exit = tx.fmin(ty).fmin(t1).fmax(t);
        let z_in = o[2] + d[2] * t;
        let z_out = o[2] + d[2] * t_exit;
        let z_low = z_in.fmin(z_out);

        if level > 0 {
            if z_low > v.max_m[iy * v.nx + ix] {
                t = t_exit + NUDGE_M;
                level = climb(&views, level, top, ix, iy, ogx + dgx * t, ogy + dgy * t);
            } else {
                level -= 1;
            }
            continue;
        }

        // A 2 cm cell: bilinear surface between its four vertices.
        let (h00, h10, h01, h11) = (
            h(r, ix, iy),
            h(r, ix + 1, iy),
            h(r, ix, iy + 1),
            h(r, ix + 1, iy + 1),
        );
        let cell_max = h00.fmax(h10).fmax(h01).fmax(h11);
        if z_low <= cell_max {
            let bilinear = |gx: f32, gy: f32| {
                let (fx, fy) = ((gx - ix as f32).clamp01(), (gy - iy as f32).clamp01());
                (h00 * (1.0 - fx) + h10 * fx) * (1.0 - fy) + (h01 * (1.0 - fx) + h11 * fx) * fy
            };
            let f_in = z_in - bilinear(gx, gy);
            let f_out = z_out - bilinear(ogx + dgx * t_exit, ogy + dgy * t_exit);
            if f_in <= 0.0 || f_out <= 0.0 {
                return Some(hit_in_cell(
                    r, ix, iy, t, t_exit, f_in, f_out, ogx, ogy, dgx, dgy,
                ));
            }
        }
        t = t_exit + NUDGE_M;
        level = climb(&views, 0, top, ix, iy, ogx + dgx * t, ogy + dgy * t);
    }
    None
}

/// How many 2 cm cells the hinted march walks before it falls back to the hierarchy.
const FINE_MARCH_CELLS: usize = 24;

enum FineMarch {
    Hit(Hit),
    /// The ray left the raster or its range.
    Left,
    /// No hit within the cells walked; resume the hierarchical march here.
    Continue(f32),
}

/// The hit inside cell `(ix, iy)` between `t` (ray height above the surface `f_in > 0`) and
/// `t_out` (`f_out <= 0`), by linear interpolation of the height difference.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn hit_in_cell(
    r: &Raster,
    ix: usize,
    iy: usize,
    t: f32,
    t_out: f32,
    f_in: f32,
    f_out: f32,
    ogx: f32,
    ogy: f32,
    dgx: f32,
    dgy: f32,
) -> Hit {
    let t_hit = if f_in <= 0.0 {
        t
    } else {
        t + (t_out - t) * f_in / (f_in - f_out)
    };
    let (h00, h10, h01, h11) = (
        h(r, ix, iy),
        h(r, ix + 1, iy),
        h(r, ix, iy + 1),
        h(r, ix + 1, iy + 1),
    );
    let (hx, hy) = (ogx + dgx * t_hit, ogy + dgy * t_hit);
    let (fx, fy) = ((hx - ix as f32).clamp01(), (hy - iy as f32).clamp01());
    let inv_res = (1.0 / r.resolution_m) as f32;
    let dhdx = ((h10 - h00) * (1.0 - fy) + (h11 - h01) * fy) * inv_res;
    let dhdy = ((h01 - h00) * (1.0 - fx) + (h11 - h10) * fx) * inv_res;
    let cell_max = h00.fmax(h10).fmax(h01).fmax(h11);
    // Colour: on a steep cell (an obstacle's wall, a canopy's edge) take the highest vertex's
    // layer, so that walls show the obstacle's colour; else the nearest vertex's.
    let (li, lj) = if cell_max - h00.fmin(h10).fmin(h01).fmin(h11) > 0.05 {
        let corners = [
            (ix, iy, h00),
            (ix + 1, iy, h10),
            (ix, iy + 1, h01),
            (ix + 1, iy + 1, h11),
        ];
        let (ci, cj, _) = corners
            .into_iter()
            .fold((ix, iy, f32::NEG_INFINITY), |best, c| {
                if c.2 > best.2 { c } else { best }
            });
        (ci, cj)
    } else {
        (ix + usize::from(fx > 0.5), iy + usize::from(fy > 0.5))
    };
    Hit {
        t_m: t_hit,
        layer: r.layer[lj * r.nx + li],
        gradient: [dhdx, dhdy],
    }
}

/// The bilinear surface of cell `(ix, iy)` at grid position `(gx, gy)` (clamped into the cell).
#[inline(always)]
fn bilinear_at(r: &Raster, ix: usize, iy: usize, gx: f32, gy: f32) -> f32 {
    let fx = (gx - ix as f32).clamp01();
    let fy = (gy - iy as f32).clamp01();
    let row0 = iy * r.nx + ix;
    let row1 = row0 + r.nx;
    let (h00, h10) = (r.visible_m[row0], r.visible_m[row0 + 1]);
    let (h01, h11) = (r.visible_m[row1], r.visible_m[row1 + 1]);
    (h00 + (h10 - h00) * fx) * (1.0 - fy) + (h01 + (h11 - h01) * fx) * fy
}

/// Walks 2 cm cells one by one (Amanatides–Woo) from `t0`, comparing the ray's height with the
/// bilinear surface where it crosses the cell edges.
#[inline(always)]
fn fine_march(
    r: &Raster,
    o: [f32; 3],
    d: [f32; 3],
    inv_dg: [f32; 2],
    t0: f32,
    t1: f32,
    max_cells: usize,
) -> FineMarch {
    let inv_res = (1.0 / r.resolution_m) as f32;
    let (ogx, ogy) = (o[0] * inv_res, o[1] * inv_res);
    let (dgx, dgy) = (d[0] * inv_res, d[1] * inv_res);
    let (cnx, cny) = (r.nx - 1, r.ny - 1);
    let (gx, gy) = ((ogx + dgx * t0).fmax(0.0), (ogy + dgy * t0).fmax(0.0));
    let mut ix = (gx as usize).min(cnx - 1);
    let mut iy = (gy as usize).min(cny - 1);
    let [inv_dgx, inv_dgy] = inv_dg;
    let mut t_max_x = if dgx > 0.0 {
        ((ix + 1) as f32 - ogx) * inv_dgx
    } else if dgx < 0.0 {
        (ix as f32 - ogx) * inv_dgx
    } else {
        f32::INFINITY
    };
    let mut t_max_y = if dgy > 0.0 {
        ((iy + 1) as f32 - ogy) * inv_dgy
    } else if dgy < 0.0 {
        (iy as f32 - ogy) * inv_dgy
    } else {
        f32::INFINITY
    };
    let (dtx, dty) = (inv_dgx.abs(), inv_dgy.abs());
    let step_x: isize = if dgx > 0.0 { 1 } else { -1 };
    let step_y: isize = if dgy > 0.0 { 1 } else { -1 };
    let surface =
        |ix: usize, iy: usize, t: f32| bilinear_at(r, ix, iy, ogx + dgx * t, ogy + dgy * t);
    let mut t = t0;
    let mut f = o[2] + d[2] * t - surface(ix, iy, t);
    if f <= 0.0 {
        return FineMarch::Hit(hit_in_cell(r, ix, iy, t, t, f, f, ogx, ogy, dgx, dgy));
    }
    let hv = &r.visible_m;
    let nx = r.nx;
    let (edge_x, edge_y) = (usize::from(dgx > 0.0), usize::from(dgy > 0.0));
    for _ in 0..max_cells {
        let cross_x = t_max_x < t_max_y;
        let t_edge = if cross_x { t_max_x } else { t_max_y }.fmax(t);
        if t_edge >= t1 {
            // The ray's range ends inside this cell.
            let f_end = o[2] + d[2] * t1 - surface(ix, iy, t1);
            if f_end <= 0.0 {
                return FineMarch::Hit(hit_in_cell(r, ix, iy, t, t1, f, f_end, ogx, ogy, dgx, dgy));
            }
            return FineMarch::Left;
        }
        // The exit lies on a cell edge, where the bilinear surface is linear between the edge's
        // two vertices: two loads instead of four.
        let h_edge = if cross_x {
            let fy = (ogy + dgy * t_edge - iy as f32).clamp01();
            let k = iy * nx + ix + edge_x;
            hv[k] + (hv[k + nx] - hv[k]) * fy
        } else {
            let fx = (ogx + dgx * t_edge - ix as f32).clamp01();
            let k = (iy + edge_y) * nx + ix;
            hv[k] + (hv[k + 1] - hv[k]) * fx
        };
        let f_next = o[2] + d[2] * t_edge - h_edge;
        if f_next <= 0.0 {
            return FineMarch::Hit(hit_in_cell(
                r, ix, iy, t, t_edge, f, f_next, ogx, ogy, dgx, dgy,
            ));
        }
        // Step into the next cell without a hard-to-predict branch: which axis is crossed
        // first flips from cell to cell along a ray.
        let (sx, sy) = if cross_x { (step_x, 0) } else { (0, step_y) };
        let (nix, niy) = (ix as isize + sx, iy as isize + sy);
        if nix < 0 || niy < 0 || nix as usize >= cnx || niy as usize >= cny {
            return FineMarch::Left;
        }
        (ix, iy) = (nix as usize, niy as usize);
        t_max_x += if cross_x { dtx } else { 0.0 };
        t_max_y += if cross_x { 0.0 } else { dty };
        t = t_edge;
        f = f_next;
    }
    FineMarch::Continue(t)
}

fn level_views(r: &Raster) -> ([LevelView<'_>; 8], usize) {
    let fine = LevelView {
        block: 1.0,
        shift: 0,
        nx: r.nx - 1,
        ny: r.ny - 1,
        max_m: &[],
    };
    let mut views = [fine; 8];
    let top = r.levels.len().min(7);
    for (k, lv) in r.levels.iter().take(top).enumerate() {
        views[k + 1] = LevelView {
            block: lv.block as f32,
            shift: lv.block.trailing_zeros(),
            nx: lv.nx,
            ny: lv.ny,
            max_m: &lv.max_m,
        };
    }
    (views, top)
}

/// The level to continue at after leaving cell `(ix, iy)` of `from`: climb while the ray has
/// also left the parent block (inside it, the parent's test already failed to skip).
#[inline]
fn climb(
    views: &[LevelView; 8],
    from: usize,
    top: usize,
    ix: usize,
    iy: usize,
    gx: f32,
    gy: f32,
) -> usize {
    let s = views[from].shift;
    let (cx, cy) = (ix << s, iy << s);
    let (gx, gy) = (gx.fmax(0.0) as usize, gy.fmax(0.0) as usize);
    let mut l = from;
    while l < top {
        let ps = views[l + 1].shift;
        if gx >> ps == cx >> ps && gy >> ps == cy >> ps {
            break;
        }
        l += 1;
    }
    l
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::Scenario;
    use std::path::Path;

    /// The column hint must not change what the camera sees beyond the raster's resolution:
    /// compare hinted and full marches, without noise, over obstacles, ramps, rocks and canopy,
    /// from several poses (including a rolled and pitched body).
    #[test]
    fn column_hint_matches_full_march() {
        let text = r#"
name = "hint"
size_m = [12.0, 12.0]
seed = 4
[robot]
start_m = [1.0, 1.0]
goal_m = [11.0, 11.0]
[ground]
roughness_m = 0.02
[[region]]
name = "wall"
shape = { rect = { min_m = [3.0, 0.5], max_m = [3.3, 4.0] } }
surface = "obstacle"
height_m = 1.2
[[region]]
name = "post"
shape = { circle = { center_m = [2.5, 2.5], radius_m = 0.06 } }
surface = "obstacle"
height_m = 0.7
[[region]]
name = "rocks"
shape = { circle = { center_m = [4.0, 4.0], radius_m = 1.5 } }
surface = "rock"
roughness_m = 0.1
[[region]]
name = "ramp"
shape = { rect = { min_m = [1.5, 3.5], max_m = [3.0, 6.0] } }
surface = "soil"
slope = { gradient = [0.0, 0.6] }
[[region]]
name = "plants"
shape = { polygon = { points_m = [[4.5, 1.0], [6.0, 1.5], [5.0, 3.0]] } }
surface = "plants"
[sensors.camera]
width = 160
height = 90
depth_noise_per_m = 0.0
color_noise = 0.0
water_dropout = 0.0
"#;
        let s = Scenario::from_toml_str(text, Path::new("hint.toml"), Path::new(".")).unwrap();
        let world = World::new(&s, s.seed);
        let cam = CameraModel::new(&s.sensors.camera, 0.4);
        let mut total = 0usize;
        let mut bad = 0usize;
        for (x, y, z, roll, pitch, yaw) in [
            (1.0, 1.0, 0.4, 0.0, 0.0, 0.8),
            (1.5, 2.0, 0.45, 0.2, -0.15, 0.3),
            (2.0, 1.5, 0.4, -0.3, 0.2, 1.2),
            (0.5, 3.0, 0.5, 0.0, 0.0, -0.4),
        ] {
            let body = RigidTransform::from_xyz_rpy([x, y, z], roll, pitch, yaw);
            let pose = body.compose(&cam.mount.body_from_camera);
            let a = cam.render_with::<true>(&world, &pose, 1, 0, 0.0);
            let b = cam.render_with::<false>(&world, &pose, 1, 0, 0.0);
            for (da, db) in a.depth_m.iter().zip(&b.depth_m) {
                total += 1;
                let same = (da.is_nan() && db.is_nan()) || (da - db).abs() <= 0.03;
                bad += usize::from(!same);
            }
        }
        // The reference run compares every pixel; allow 0.1 % for rounding at silhouettes.
        assert!(bad * 1000 <= total, "{bad} of {total} pixels differ");
    }
}
