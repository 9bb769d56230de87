//! Slope (`G2`) and roughness (`G1`) from a least-squares plane per cell (method.md 1).
//!
//! For every cell, a plane `z = a + b x + c y` is fitted to the known heights in the square
//! window of half-size `round(window_radius_m / resolution)` cells around it. The slope is the
//! angle between the plane's normal and the up axis, `atan(hypot(b, c))`; the roughness is the
//! standard deviation of the heights from the plane, `sqrt(RSS / (n - 3))` (the unbiased
//! estimate: three parameters were fitted).
//!
//! Fitting from scratch costs `O(window)` per cell. Instead, the sums the normal equations need
//! over known cells (`n, Σz, Σxz, Σyz, Σzz`) come from integral images in four look-ups each, so
//! the whole map costs `O(cells)` whatever the window; the coordinate moments (`Σu, Σuu, ...`)
//! of a full window are constants, and only windows with unknown cells sum them directly. Sums
//! run in `f64`
//! with heights taken relative to the map's mean height, because `Σzz - n·mean²` cancels badly
//! in `f32` at centimetre roughness.

use serde::{Deserialize, Serialize};

use crate::elevation::ELEVATION;
use crate::grid_map::{GridMap, GridMapError};

pub const SLOPE: &str = "slope";
pub const ROUGHNESS: &str = "roughness";

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SlopeConfig {
    /// Half-size of the fitting window (method.md: radius 0.15 m).
    pub window_radius_m: f64,
    /// A cell whose window holds fewer known heights than this gets no slope or roughness.
    pub min_known_cells: usize,
}

impl Default for SlopeConfig {
    fn default() -> Self {
        Self {
            window_radius_m: 0.15,
            min_known_cells: 6,
        }
    }
}

/// Reusable scratch space, so that a 5 Hz pipeline allocates nothing per frame.
#[derive(Clone, Debug, Default)]
pub struct SlopeEstimator {
    config: SlopeConfig,
    /// Integral image, `CHANNELS` interleaved values per entry, `(width + 1) * (height + 1)`.
    integral: Vec<f64>,
    heights: Vec<f32>,
    slope: Vec<f32>,
    roughness: Vec<f32>,
}

/// Integral-image channels: count, and the sums of z, x z, y z and z^2.
const CHANNELS: usize = 5;

impl SlopeEstimator {
    pub fn new(config: SlopeConfig) -> Self {
        Self {
            config,
            ..Self::default()
        }
    }

    pub fn config(&self) -> &SlopeConfig {
        &self.config
    }

    /// Computes the `slope` (radians) and `roughness` (metres) layers of `map` from its
    /// `elevation` layer.
    pub fn update(&mut self, map: &mut GridMap) -> Result<(), GridMapError> {
        let elevation = map.require_layer(ELEVATION)?;
        let slope_id = map.ensure_layer(SLOPE);
        let rough_id = map.ensure_layer(ROUGHNESS);
        let (w, h) = (map.width(), map.height());
        let mut heights = std::mem::take(&mut self.heights);
        heights.resize(w * h, f32::NAN);
        map.copy_row_major(elevation, &mut heights);
        let mut slope = std::mem::take(&mut self.slope);
        let mut roughness = std::mem::take(&mut self.roughness);
        slope.resize(w * h, f32::NAN);
        roughness.resize(w * h, f32::NAN);
        self.compute(
            &heights,
            w,
            h,
            map.resolution_m(),
            &mut slope,
            &mut roughness,
        );
        map.write_row_major(slope_id, &slope)?;
        map.write_row_major(rough_id, &roughness)?;
        self.heights = heights;
        self.slope = slope;
        self.roughness = roughness;
        Ok(())
    }

    /// The same on plain row-major slices (`heights[y * width + x]`, NaN = unknown).
    pub fn compute(
        &mut self,
        heights: &[f32],
        width: usize,
        height: usize,
        resolution_m: f64,
        slope_rad: &mut [f32],
        roughness_m: &mut [f32],
    ) {
        let n_cells = width * height;
        assert!(
            heights.len() == n_cells && slope_rad.len() == n_cells && roughness_m.len() == n_cells,
            "slices must hold width * height values"
        );
        let (sum, count) = heights
            .iter()
            .filter(|z| z.is_finite())
            .fold((0.0_f64, 0_usize), |(s, c), &z| (s + z as f64, c + 1));
        if count == 0 {
            slope_rad.fill(f32::NAN);
            roughness_m.fill(f32::NAN);
            return;
        }
        let z_ref = sum / count as f64;
        self.build_integral(heights, width, height, z_ref);

        let r = (self.config.window_radius_m / resolution_m)
            .round()
            .max(1.0) as usize;
        let min_known = self.config.min_known_cells.max(4) as f64;
        let stride = width + 1;
        let ii = &self.integral;
        // A full window's coordinate moments about its centre are constants: sum(u) = sum(v) =
        // sum(uv) = 0 and sum(u^2) = sum(v^2) = n r (r + 1) / 3. Only windows with unknown cells
        // need their moments summed from the cells themselves.
        let side = (2 * r + 1) as f64;
        let full = side * side;
        let full_uu = full * (r * (r + 1)) as f64 / 3.0;
        for y in 0..height {
            let y0 = y.saturating_sub(r);
            let y1 = (y + r + 1).min(height);
            for x in 0..width {
                let out = y * width + x;
                if !heights[out].is_finite() {
                    slope_rad[out] = f32::NAN;
                    roughness_m[out] = f32::NAN;
                    continue;
                }
                let x0 = x.saturating_sub(r);
                let x1 = (x + r + 1).min(width);
                let a = (y1 * stride + x1) * CHANNELS;
                let b = (y0 * stride + x1) * CHANNELS;
                let c = (y1 * stride + x0) * CHANNELS;
                let d = (y0 * stride + x0) * CHANNELS;
                let mut z = [0.0_f64; CHANNELS];
                for k in 0..CHANNELS {
                    z[k] = ii[a + k] - ii[b + k] - ii[c + k] + ii[d + k];
                }
                // z = [n, sum z, sum x z, sum y z, sum z^2] with x, y the map's cell indices.
                let n = z[0];
                if n < min_known {
                    slope_rad[out] = f32::NAN;
                    roughness_m[out] = f32::NAN;
                    continue;
                }
                let (fx, fy) = (x as f64, y as f64);
                // Moments about the window's centre cell (u = x' - x, v = y' - y).
                let (su, sv, suu, suv, svv) = if n == full {
                    (0.0, 0.0, full_uu, 0.0, full_uu)
                } else {
                    let mut m = [0.0_f64; 5];
                    for yy in y0..y1 {
                        let v = yy as f64 - fy;
                        for xx in x0..x1 {
                            if heights[yy * width + xx].is_finite() {
                                let u = xx as f64 - fx;
                                m[0] += u;
                                m[1] += v;
                                m[2] += u * u;
                                m[3] += u * v;
                                m[4] += v * v;
                            }
                        }
                    }
                    (m[0], m[1], m[2], m[3], m[4])
                };
                let sums = [
                    n,
                    su,
                    sv,
                    suu,
                    suv,
                    svv,
                    z[1],
                    z[2] - fx * z[1],
                    z[3] - fy * z[1],
                    z[4],
                ];
                let (g, rss) = fit_plane(&sums);
                match g {
                    Some((gx, gy)) => {
                        // Gradients are per cell; divide by the resolution for metres per metre.
                        let grad = (gx * gx + gy * gy).sqrt() / resolution_m;
                        slope_rad[out] = atan_non_negative(grad) as f32;
                        roughness_m[out] = (rss.max(0.0) / (n - 3.0)).sqrt() as f32;
                    }
                    None => {
                        slope_rad[out] = f32::NAN;
                        roughness_m[out] = f32::NAN;
                    }
                }
            }
        }
    }

    fn build_integral(&mut self, heights: &[f32], width: usize, height: usize, z_ref: f64) {
        let stride = width + 1;
        self.integral.clear();
        self.integral.resize(stride * (height + 1) * CHANNELS, 0.0);
        let ii = &mut self.integral;
        for y in 0..height {
            let mut row = [0.0_f64; CHANNELS];
            let fy = y as f64;
            for x in 0..width {
                let z = heights[y * width + x];
                if z.is_finite() {
                    let z = z as f64 - z_ref;
                    let v = [1.0, z, x as f64 * z, fy * z, z * z];
                    for k in 0..CHANNELS {
                        row[k] += v[k];
                    }
                }
                let above = (y * stride + x + 1) * CHANNELS;
                let here = ((y + 1) * stride + x + 1) * CHANNELS;
                for k in 0..CHANNELS {
                    ii[here + k] = ii[above + k] + row[k];
                }
            }
        }
    }
}

/// `atan(x)` for `x >= 0` within 5e-6 rad: an odd degree-11 least-squares polynomial on
/// [0, 1] and `pi/2 - atan(1/x)` beyond. Several times cheaper than the library call.
#[inline]
fn atan_non_negative(x: f64) -> f64 {
    let (t, flip) = if x > 1.0 { (1.0 / x, true) } else { (x, false) };
    let t2 = t * t;
    let a = t
        * (0.999_980_048_6
            + t2 * (-0.332_693_990_5
                + t2 * (0.194_016_960_0
                    + t2 * (-0.117_687_304_6 + t2 * (0.054_073_543_9 - t2 * 0.012_295_905_2)))));
    if flip {
        std::f64::consts::FRAC_PI_2 - a
    } else {
        a
    }
}

/// Solves the least-squares plane from the window sums; returns the gradient (per cell) and the
/// residual sum of squares, or no gradient when the known cells are collinear.
fn fit_plane(s: &[f64; 10]) -> (Option<(f64, f64)>, f64) {
    let n = s[0];
    let (mx, my, mz) = (s[1] / n, s[2] / n, s[6] / n);
    // Centred second moments (sums, not means).
    let sxx = s[3] - n * mx * mx;
    let sxy = s[4] - n * mx * my;
    let syy = s[5] - n * my * my;
    let sxz = s[7] - n * mx * mz;
    let syz = s[8] - n * my * mz;
    let szz = s[9] - n * mz * mz;
    let det = sxx * syy - sxy * sxy;
    if det.abs() < 1e-9 * (sxx * syy).abs().max(1e-12) || det <= 0.0 {
        return (None, 0.0);
    }
    let gx = (syy * sxz - sxy * syz) / det;
    let gy = (sxx * syz - sxy * sxz) / det;
    let rss = szz - gx * sxz - gy * syz;
    (Some((gx, gy)), rss)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid_map::{Geometry, Index, Position};

    /// A deterministic Gaussian source for tests (SplitMix64 + Box-Muller).
    pub(crate) struct Gauss(u64);
    impl Gauss {
        fn uniform(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        }
        pub(crate) fn sample(&mut self) -> f64 {
            let u1 = self.uniform().max(1e-300);
            let u2 = self.uniform();
            (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
        }
    }

    fn map_from(width: usize, height: usize, f: impl Fn(f64, f64) -> f32) -> GridMap {
        let g = Geometry::new(0.05, width, height, Position::new(0.0, 0.0)).unwrap();
        let mut map = GridMap::new(g, &[ELEVATION]).unwrap();
        let id = map.layer_id(ELEVATION).unwrap();
        for y in 0..height {
            for x in 0..width {
                let p = g.position_of(Index::new(x, y));
                map.set(id, Index::new(x, y), f(p.x, p.y));
            }
        }
        map
    }

    #[test]
    fn a_plane_tilted_20_degrees_has_slope_20_degrees() {
        let grad = 20.0_f64.to_radians().tan();
        // Tilted along a diagonal direction, so that both gradient components matter.
        let (cx, cy) = (30.0_f64.to_radians().cos(), 30.0_f64.to_radians().sin());
        let mut map = map_from(60, 50, |x, y| (grad * (cx * x + cy * y)) as f32 + 1.5);
        SlopeEstimator::new(SlopeConfig::default())
            .update(&mut map)
            .unwrap();
        let slope = map.layer_id(SLOPE).unwrap();
        let rough = map.layer_id(ROUGHNESS).unwrap();
        for y in 3..47 {
            for x in 3..57 {
                let s = map.get(slope, Index::new(x, y)).unwrap().to_degrees();
                assert!((s - 20.0).abs() <= 0.5, "slope {s} at ({x}, {y})");
                let r = map.get(rough, Index::new(x, y)).unwrap();
                assert!(r < 1e-3, "a plane is smooth, got roughness {r}");
            }
        }
    }

    #[test]
    fn noise_on_a_flat_plane_gives_its_standard_deviation_as_roughness() {
        for sigma in [0.005, 0.02, 0.05] {
            let mut gauss = Gauss(42);
            let noise: Vec<f32> = (0..80 * 80)
                .map(|_| (sigma * gauss.sample()) as f32)
                .collect();
            let mut map = map_from(80, 80, |_, _| 0.0);
            let id = map.layer_id(ELEVATION).unwrap();
            map.write_row_major(id, &noise).unwrap();
            SlopeEstimator::new(SlopeConfig::default())
                .update(&mut map)
                .unwrap();
            let rough = map.to_row_major(map.layer_id(ROUGHNESS).unwrap());
            // The mean over interior cells: each cell's estimate scatters, their mean must not.
            let interior: Vec<f64> = (3..77)
                .flat_map(|y| (3..77).map(move |x| (x, y)))
                .map(|(x, y)| rough[y * 80 + x] as f64)
                .collect();
            let mean = interior.iter().sum::<f64>() / interior.len() as f64;
            assert!(
                (mean / sigma - 1.0).abs() <= 0.10,
                "roughness {mean} for noise {sigma}"
            );
            let slope = map.to_row_major(map.layer_id(SLOPE).unwrap());
            assert!(slope[40 * 80 + 40].to_degrees() < 25.0);
        }
    }

    #[test]
    fn unknown_cells_are_skipped_and_too_few_give_unknown() {
        // Checkerboard of unknown cells on a 10 degree ramp: the fit uses the known half.
        let grad = 10.0_f64.to_radians().tan();
        let mut map = map_from(30, 30, |x, _| (grad * x) as f32);
        let id = map.layer_id(ELEVATION).unwrap();
        for y in 0..30 {
            for x in 0..30 {
                if (x + y) % 2 == 0 {
                    map.set(id, Index::new(x, y), f32::NAN);
                }
            }
        }
        let mut est = SlopeEstimator::new(SlopeConfig::default());
        est.update(&mut map).unwrap();
        let s = map.at(SLOPE, Index::new(15, 16)).unwrap().to_degrees();
        assert!((s - 10.0).abs() < 0.1, "{s}");
        assert!(map.at(SLOPE, Index::new(15, 15)).unwrap().is_nan());
        // A single known cell has no neighbours to fit a plane through.
        let mut lonely = map_from(10, 10, |_, _| f32::NAN);
        let id = lonely.layer_id(ELEVATION).unwrap();
        lonely.set(id, Index::new(5, 5), 1.0);
        est.update(&mut lonely).unwrap();
        assert!(lonely.at(SLOPE, Index::new(5, 5)).unwrap().is_nan());
        assert!(lonely.at(ROUGHNESS, Index::new(5, 5)).unwrap().is_nan());
    }

    #[test]
    fn fast_atan_is_within_5e6_rad() {
        for i in 0..=10_000 {
            let x = i as f64 / 500.0;
            assert!((atan_non_negative(x) - x.atan()).abs() < 5e-6, "x = {x}");
        }
        assert!((atan_non_negative(1e9) - std::f64::consts::FRAC_PI_2).abs() < 1e-5);
    }

    #[test]
    fn a_step_is_steep_and_rough() {
        let mut map = map_from(40, 40, |x, _| if x < 1.0 { 0.0 } else { 0.3 });
        SlopeEstimator::new(SlopeConfig::default())
            .update(&mut map)
            .unwrap();
        let at_edge = map.at(SLOPE, Index::new(20, 20)).unwrap().to_degrees();
        let far = map.at(SLOPE, Index::new(5, 20)).unwrap().to_degrees();
        assert!(at_edge > 30.0, "{at_edge}");
        assert!(far < 0.01, "{far}");
        assert!(map.at(ROUGHNESS, Index::new(20, 20)).unwrap() > 0.05);
    }
}
