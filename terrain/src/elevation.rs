//! Elevation mapping: point clouds fused into a height layer and its variance, one 1-D Kalman
//! step per point (method.md 1).
//!
//! The measurement variance comes from the sensor model `sigma_z = k * range^2` (k = 0.01 for the
//! D435 class), so far points count less than near ones. Between frames the variance grows by a
//! process noise (time is passed in), so that a map never freezes and can follow a change.
//!
//! Like elevation_mapping (Fankhauser et al.), a measurement far *above* the estimate (outside a
//! Mahalanobis gate) replaces it, because the robot must see the top of what it steps on or into;
//! one far *below* is dropped, because it is most often a ray that grazed an edge.

use serde::{Deserialize, Serialize};

use crate::grid_map::{GridMap, LayerId};

/// Layer names written by [`ElevationMapper`].
pub const ELEVATION: &str = "elevation";
pub const ELEVATION_VARIANCE: &str = "elevation_variance";

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ElevationConfig {
    /// `sigma_z = sensor_noise_per_m2 * range^2` (metres of standard deviation per square metre of
    /// range); 0.01 for a RealSense D435.
    pub sensor_noise_per_m2: f64,
    /// Variance never drops below this, so that one cell cannot become certain forever.
    pub min_variance_m2: f64,
    /// Variance added per second between updates (the world or the pose estimate may change).
    pub process_noise_m2_per_s: f64,
    /// A measurement more than this many standard deviations above the estimate replaces it.
    pub mahalanobis_gate: f64,
    /// Points nearer or farther from the sensor than this are ignored.
    pub min_range_m: f64,
    pub max_range_m: f64,
}

impl Default for ElevationConfig {
    fn default() -> Self {
        Self {
            sensor_noise_per_m2: 0.01,
            min_variance_m2: 1e-6,
            process_noise_m2_per_s: 1e-5,
            mahalanobis_gate: 4.0,
            min_range_m: 0.1,
            max_range_m: 8.0,
        }
    }
}

/// What one `integrate` call did, for logs and tests (counts of points).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct IntegrationStats {
    pub fused: usize,
    pub replaced: usize,
    pub dropped_below: usize,
    pub outside_map: usize,
    pub invalid: usize,
}

/// Fuses point clouds into the `elevation` and `elevation_variance` layers of a map.
///
/// One frame's points are first combined per cell into their information-weighted mean (weight
/// `1 / sigma^2`), which is exactly what fusing them one by one with the Kalman step gives; the
/// cell then takes one Kalman step with that mean and variance `1 / sum(w)`. Besides being the
/// same estimate, this breaks the dependency of each point on the previous point of the same
/// cell (dozens of points share a cell near the camera), which made the per-point loop
/// latency-bound. The gate compares the frame's mean in the cell with the estimate before the
/// frame.
#[derive(Clone, Debug)]
pub struct ElevationMapper {
    config: ElevationConfig,
    /// Per-cell accumulators of the current frame, in storage order: sum of weights, sum of
    /// weighted heights, point count.
    scratch: Vec<[f32; 3]>,
    touched: Vec<u32>,
}

impl ElevationMapper {
    pub fn new(config: ElevationConfig) -> Self {
        Self {
            config,
            scratch: Vec::new(),
            touched: Vec::new(),
        }
    }

    pub fn config(&self) -> &ElevationConfig {
        &self.config
    }

    /// The layers this mapper writes, created if missing.
    pub fn layers(map: &mut GridMap) -> (LayerId, LayerId) {
        (
            map.ensure_layer(ELEVATION),
            map.ensure_layer(ELEVATION_VARIANCE),
        )
    }

    /// Grows every known cell's variance by the process noise over `dt_s` seconds.
    pub fn predict(&self, map: &mut GridMap, dt_s: f64) {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return;
        }
        let (_, var) = Self::layers(map);
        let q = (self.config.process_noise_m2_per_s * dt_s) as f32;
        for v in map.storage_mut(var) {
            // NaN stays NaN: an unknown cell has no variance to grow.
            *v += q;
        }
    }

    /// Fuses one frame's `points` (world frame, metres) seen from `sensor_origin` (world frame)
    /// into `map`.
    pub fn integrate(
        &mut self,
        map: &mut GridMap,
        sensor_origin: [f64; 3],
        points: &[[f32; 3]],
    ) -> IntegrationStats {
        let (elevation, variance) = Self::layers(map);
        let geometry = *map.geometry();
        let mut stats = IntegrationStats::default();

        // Everything in the hot loop is f32 and relative to the map origin, so that the index
        // computation is one multiply and one truncation per axis.
        let origin = geometry.origin();
        let inv_res = (1.0 / geometry.resolution_m) as f32;
        let ox = origin.x as f32;
        let oy = origin.y as f32;
        let (w, h) = (geometry.width, geometry.height);
        let (sx, sy, sz) = (
            sensor_origin[0] as f32,
            sensor_origin[1] as f32,
            sensor_origin[2] as f32,
        );
        let inv_k2 =
            (1.0 / (self.config.sensor_noise_per_m2 * self.config.sensor_noise_per_m2)) as f32;
        let max_weight = (1.0 / self.config.min_variance_m2) as f32;
        let min_var = self.config.min_variance_m2 as f32;
        let gate2 = (self.config.mahalanobis_gate * self.config.mahalanobis_gate) as f32;
        let min_r2 = (self.config.min_range_m * self.config.min_range_m) as f32;
        let max_r2 = (self.config.max_range_m * self.config.max_range_m) as f32;

        let (row_base, col) = map.storage_tables();
        self.scratch.clear();
        self.scratch.resize(geometry.len(), [0.0; 3]);
        self.touched.clear();

        for p in points {
            let (px, py, pz) = (p[0], p[1], p[2]);
            let (dx, dy, dz) = (px - sx, py - sy, pz - sz);
            let r2 = dx * dx + dy * dy + dz * dz;
            // NaN fails both comparisons, so this also drops non-finite points.
            if !(r2 >= min_r2 && r2 <= max_r2) {
                stats.invalid += 1;
                continue;
            }
            // Shifted by one cell, so that everything left of or below the map truncates to 0
            // (`as` saturates) and one unsigned comparison per axis rejects it.
            let ix = ((px - ox) * inv_res + 1.0) as usize;
            let iy = ((py - oy) * inv_res + 1.0) as usize;
            if ix.wrapping_sub(1) >= w || iy.wrapping_sub(1) >= h {
                stats.outside_map += 1;
                continue;
            }
            let offset = row_base[iy - 1] + col[ix - 1];
            // sigma = k r^2, so the variance is k^2 r^4 and the weight its inverse.
            let weight = (inv_k2 / (r2 * r2)).min(max_weight);
            let acc = &mut self.scratch[offset];
            if acc[2] == 0.0 {
                self.touched.push(offset as u32);
            }
            acc[0] += weight;
            acc[1] += weight * pz;
            acc[2] += 1.0;
        }

        let (heights, variances) = map.storage_two_mut(elevation, variance);
        for &offset in &self.touched {
            let offset = offset as usize;
            let [sum_w, sum_wz, count] = self.scratch[offset];
            let n = count as usize;
            let z = sum_wz / sum_w;
            let meas_var = (1.0 / sum_w).max(min_var);
            let prior_h = heights[offset];
            let prior_v = variances[offset];
            if prior_h.is_nan() || prior_v.is_nan() {
                heights[offset] = z;
                variances[offset] = meas_var;
                stats.fused += n;
                continue;
            }
            let innovation = z - prior_h;
            let total = prior_v + meas_var;
            if innovation * innovation > gate2 * total {
                if innovation > 0.0 {
                    heights[offset] = z;
                    variances[offset] = meas_var;
                    stats.replaced += n;
                } else {
                    stats.dropped_below += n;
                }
                continue;
            }
            heights[offset] = prior_h + prior_v / total * innovation;
            variances[offset] = (prior_v * meas_var / total).max(min_var);
            stats.fused += n;
        }
        stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid_map::{Geometry, Index, Position};

    fn map() -> GridMap {
        GridMap::new(
            Geometry::centered(0.05, 2.0, 2.0, Position::new(0.0, 0.0)).unwrap(),
            &[],
        )
        .unwrap()
    }

    #[test]
    fn kalman_fusion_matches_the_closed_form() {
        let mut mapper = ElevationMapper::new(ElevationConfig {
            process_noise_m2_per_s: 0.0,
            ..ElevationConfig::default()
        });
        let mut m = map();
        // Sensor 1 m above a point: sigma = 0.01 m, variance 1e-4.
        let origin = [0.02, 0.02, 1.0];
        let zs = [0.004_f32, -0.003, 0.001, 0.006];
        for z in zs {
            mapper.integrate(&mut m, origin, &[[0.02, 0.02, z]]);
        }
        let i = m.geometry().index_of(Position::new(0.02, 0.02)).unwrap();
        let h = m.at(ELEVATION, i).unwrap();
        let v = m.at(ELEVATION_VARIANCE, i).unwrap();
        // Equal variances: the mean of the measurements, variance sigma^2 / n. The range differs
        // by a few millimetres between points; the closed form with their exact variances:
        let vars: Vec<f64> = zs
            .iter()
            .map(|&z| {
                let r2 = (1.0 - z as f64).powi(2);
                1e-4 * r2 * r2
            })
            .collect();
        let inv: f64 = vars.iter().map(|v| 1.0 / v).sum();
        let mean: f64 = zs
            .iter()
            .zip(&vars)
            .map(|(&z, v)| z as f64 / v)
            .sum::<f64>()
            / inv;
        assert!((h as f64 - mean).abs() < 1e-6, "{h} vs {mean}");
        assert!(
            ((v as f64) - 1.0 / inv).abs() < 1e-9,
            "{v} vs {}",
            1.0 / inv
        );
    }

    #[test]
    fn variance_grows_with_range() {
        let mut mapper = ElevationMapper::new(ElevationConfig::default());
        let mut m = map();
        mapper.integrate(&mut m, [0.0, 0.0, 1.0], &[[0.51, 0.01, 0.0]]);
        mapper.integrate(&mut m, [-3.0, 0.0, 1.0], &[[-0.51, 0.01, 0.0]]);
        let near = m
            .at_position(ELEVATION_VARIANCE, Position::new(0.51, 0.01))
            .unwrap();
        let far = m
            .at_position(ELEVATION_VARIANCE, Position::new(-0.51, 0.01))
            .unwrap();
        // r^2 = 1.2602 vs 7.2002: the variance scales with r^4.
        let expected = (7.2002_f32 / 1.2602).powi(2);
        assert!((far / near / expected - 1.0).abs() < 1e-3, "{near} {far}");
    }

    #[test]
    fn gate_keeps_the_top_surface() {
        let mut mapper = ElevationMapper::new(ElevationConfig::default());
        let mut m = map();
        let o = [0.0, 0.0, 1.0];
        mapper.integrate(&mut m, o, &[[0.1, 0.1, 0.0]]);
        // Something 0.3 m tall appears: far above the estimate, it replaces it.
        let up = mapper.integrate(&mut m, o, &[[0.1, 0.1, 0.3]]);
        assert_eq!(up.replaced, 1);
        // A lone point far below is a grazing ray: dropped.
        let down = mapper.integrate(&mut m, o, &[[0.1, 0.1, 0.0]]);
        assert_eq!(down.dropped_below, 1);
        let h = m.at_position(ELEVATION, Position::new(0.1, 0.1)).unwrap();
        assert!((h - 0.3).abs() < 1e-6);
    }

    #[test]
    fn one_frame_is_the_information_weighted_mean_of_its_points() {
        // Two points in one cell, at slightly different ranges from one sensor origin.
        let mut batch = ElevationMapper::new(ElevationConfig::default());
        let mut m2 = map();
        let s2 = batch.integrate(
            &mut m2,
            [0.015, 0.015, 1.0],
            &[[0.01, 0.01, 0.01], [0.02, 0.02, 0.03]],
        );
        assert_eq!(s2.fused, 2);
        let h = m2
            .at_position(ELEVATION, Position::new(0.01, 0.01))
            .unwrap();
        let r2a = 0.005_f64.powi(2) * 2.0 + 0.99_f64.powi(2);
        let r2b = 0.005_f64.powi(2) * 2.0 + 0.97_f64.powi(2);
        let (wa, wb) = (1.0 / (1e-4 * r2a * r2a), 1.0 / (1e-4 * r2b * r2b));
        let expected = (wa * 0.01 + wb * 0.03) / (wa + wb);
        assert!((h as f64 - expected).abs() < 1e-6, "{h} vs {expected}");
        let v = m2
            .at_position(ELEVATION_VARIANCE, Position::new(0.01, 0.01))
            .unwrap();
        assert!((v as f64 - 1.0 / (wa + wb)).abs() < 1e-9);
    }

    #[test]
    fn invalid_and_outside_points_are_counted_not_fused() {
        let mut mapper = ElevationMapper::new(ElevationConfig::default());
        let mut m = map();
        let stats = mapper.integrate(
            &mut m,
            [0.0, 0.0, 1.0],
            &[
                [f32::NAN, 0.0, 0.0],
                [5.0, 0.0, 0.0],
                [-1.5, 0.0, 0.0],
                [0.0, 0.0, 0.95],
            ],
        );
        assert_eq!(stats.invalid, 2, "NaN and too near");
        assert_eq!(stats.outside_map, 2);
        assert_eq!(stats.fused, 0);
        assert!(m.at(ELEVATION, Index::new(20, 20)).unwrap().is_nan());
    }

    #[test]
    fn integration_follows_the_circular_buffer() {
        let mut mapper = ElevationMapper::new(ElevationConfig::default());
        let mut m = map();
        m.move_to(Position::new(0.37, -0.61));
        let p = Position::new(1.1, -1.4);
        mapper.integrate(&mut m, [0.0, 0.0, 1.0], &[[p.x as f32, p.y as f32, 0.25]]);
        assert_eq!(m.at_position(ELEVATION, p), Some(0.25));
        let id = m.layer_id(ELEVATION).unwrap();
        let known = m.storage(id).iter().filter(|v| !v.is_nan()).count();
        assert_eq!(known, 1);
    }

    #[test]
    fn predict_grows_known_variances_only() {
        let mut mapper = ElevationMapper::new(ElevationConfig::default());
        let mut m = map();
        mapper.integrate(&mut m, [0.0, 0.0, 1.0], &[[0.1, 0.1, 0.0]]);
        let before = m
            .at_position(ELEVATION_VARIANCE, Position::new(0.1, 0.1))
            .unwrap();
        mapper.predict(&mut m, 2.0);
        let after = m
            .at_position(ELEVATION_VARIANCE, Position::new(0.1, 0.1))
            .unwrap();
        assert!((after - before - 2e-5).abs() < 1e-9);
        assert!(m.at(ELEVATION_VARIANCE, Index::new(0, 0)).unwrap().is_nan());
    }
}
