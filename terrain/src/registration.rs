//! Registration of local maps into the global map: a per-cell 1-D Kalman update per layer
//! (method.md 4).
//!
//! ```text
//! mu_t  = (s_m^2 * mu_{t-1} + s_{t-1}^2 * z) / (s_m^2 + s_{t-1}^2)
//! s_t^2 = (s_m^2 * s_{t-1}^2) / (s_m^2 + s_{t-1}^2)
//! ```
//!
//! `z` is the local value and `s_m^2` its measurement variance: a per-cell variance layer of the
//! local map where the source provides one (geometry from the sensor model, traversability by the
//! branch of Algorithm 1 that decided it), or a per-layer constant. Both maps lie on the same
//! world lattice (see [`crate::grid_map`]), so registration is a cell-for-cell loop over the
//! overlap, row by row, with no resampling.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::grid_map::{GridMap, GridMapError};

/// One Kalman step; an unknown prior takes the measurement as it is.
#[inline]
pub fn kalman_update(mu: f32, var: f32, z: f32, var_m: f32) -> (f32, f32) {
    if mu.is_nan() || var.is_nan() {
        return (z, var_m);
    }
    let total = var_m + var;
    ((var_m * mu + var * z) / total, var_m * var / total)
}

/// How one layer is fused.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LayerFusion {
    /// The layer, by the same name in the local and the global map.
    pub layer: String,
    /// The local map's per-cell measurement variance layer, if it has one.
    #[serde(default)]
    pub variance_layer: Option<String>,
    /// The measurement variance where no variance layer gives one.
    pub variance: f32,
    /// The fused variance never drops below this, so that the global map can still follow the
    /// world when it changes (a probe after a hundred frames of vision must still count).
    #[serde(default)]
    pub min_variance: f32,
}

impl LayerFusion {
    /// The global map's variance layer for `layer`.
    pub fn global_variance_layer(&self) -> String {
        format!("{}_variance", self.layer)
    }
}

#[derive(Debug, Error, PartialEq)]
pub enum RegistrationError {
    #[error(
        "local map resolution {local} m differs from the global map's {global} m; \
         resample before registering"
    )]
    ResolutionMismatch { local: f64, global: f64 },
    #[error(transparent)]
    Map(#[from] GridMapError),
}

/// What one registration did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RegistrationStats {
    /// Cells of the local map that fell inside the global map.
    pub overlap_cells: usize,
    /// Cell updates summed over layers (known local values fused).
    pub updates: usize,
    /// Global cells whose value changed by more than the caller's threshold, summed over layers.
    pub changed: usize,
}

/// Fuses `local` into `global` for every layer in `layers`. Missing global layers (and their
/// `_variance` companions) are created; a local map without a layer contributes nothing to it.
/// `change_threshold` counts the global cells that moved by more than it (for replanning).
pub fn register(
    global: &mut GridMap,
    local: &GridMap,
    layers: &[LayerFusion],
    change_threshold: f32,
) -> Result<RegistrationStats, RegistrationError> {
    let (lg, gg) = (*local.geometry(), *global.geometry());
    if (lg.resolution_m - gg.resolution_m).abs() > 1e-9 * gg.resolution_m {
        return Err(RegistrationError::ResolutionMismatch {
            local: lg.resolution_m,
            global: gg.resolution_m,
        });
    }
    // The overlap in local logical coordinates.
    let dx = lg.origin_cell[0] - gg.origin_cell[0];
    let dy = lg.origin_cell[1] - gg.origin_cell[1];
    let x0 = (-dx).max(0);
    let y0 = (-dy).max(0);
    let x1 = (lg.width as i64).min(gg.width as i64 - dx);
    let y1 = (lg.height as i64).min(gg.height as i64 - dy);
    let mut stats = RegistrationStats::default();
    if x1 <= x0 || y1 <= y0 {
        return Ok(stats);
    }
    let (x0, x1, y0, y1) = (x0 as usize, x1 as usize, y0 as usize, y1 as usize);
    stats.overlap_cells = (x1 - x0) * (y1 - y0);
    let (g_rows, g_cols) = global.storage_tables();

    for spec in layers {
        let Some(local_id) = local.layer_id(&spec.layer) else {
            continue;
        };
        let local_var_id = spec
            .variance_layer
            .as_deref()
            .and_then(|name| local.layer_id(name));
        let value_id = global.ensure_layer(&spec.layer);
        let var_id = global.ensure_layer(&spec.global_variance_layer());
        let values = local.storage(local_id);
        let variances = local_var_id.map(|id| local.storage(id));
        let (g_val, g_var) = global.storage_two_mut(value_id, var_id);
        let min_var = spec.min_variance;
        let default_var = spec.variance;
        for y in y0..y1 {
            let gy = (y as i64 + dy) as usize;
            let g_row = g_rows[gy];
            // Walk the local row as its (at most two) contiguous storage runs.
            for (offset, run_x, len) in local.row_runs(y) {
                let lo = run_x.max(x0);
                let hi = (run_x + len).min(x1);
                for x in lo..hi {
                    let l = offset + (x - run_x);
                    let z = values[l];
                    if z.is_nan() {
                        continue;
                    }
                    let var_m = match variances {
                        Some(v) if v[l].is_finite() && v[l] > 0.0 => v[l],
                        _ => default_var,
                    };
                    let g = g_row + g_cols[(x as i64 + dx) as usize];
                    let (mu, var) = kalman_update(g_val[g], g_var[g], z, var_m);
                    let old = g_val[g];
                    // A newly known cell (old NaN) counts as changed.
                    if old.is_nan() || (mu - old).abs() > change_threshold {
                        stats.changed += 1;
                    }
                    g_val[g] = mu;
                    g_var[g] = var.max(min_var);
                    stats.updates += 1;
                }
            }
        }
    }
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid_map::{Geometry, Index, Position};

    #[test]
    fn kalman_update_matches_the_closed_form() {
        // Closed form: the inverse-variance weighted mean and the harmonic variance.
        let check = |mu: f32, var: f32, z: f32, var_m: f32| {
            let (m, v) = kalman_update(mu, var, z, var_m);
            let w = 1.0 / var + 1.0 / var_m;
            let expected_mu = (mu / var + z / var_m) / w;
            assert!((m - expected_mu).abs() < 1e-6, "{m} vs {expected_mu}");
            assert!((v - 1.0 / w).abs() < 1e-7, "{v} vs {}", 1.0 / w);
        };
        check(0.8, 0.05, 0.16, 1e-4);
        check(1.0, 1.0, 0.0, 1.0);
        check(0.2, 0.001, 0.9, 0.05);
        // Equal variances: the mean, half the variance.
        let (m, v) = kalman_update(0.2, 0.1, 0.6, 0.1);
        assert!((m - 0.4).abs() < 1e-6 && (v - 0.05).abs() < 1e-7);
        // Unknown prior: the measurement.
        assert_eq!(kalman_update(f32::NAN, f32::NAN, 0.3, 0.2), (0.3, 0.2));
        // N equal measurements: the mean and var / N.
        let (mut mu, mut var) = (f32::NAN, f32::NAN);
        for z in [0.1_f32, 0.2, 0.3, 0.4] {
            (mu, var) = kalman_update(mu, var, z, 0.02);
        }
        assert!((mu - 0.25).abs() < 1e-6 && (var - 0.005).abs() < 1e-8);
    }

    fn spec(variance_layer: Option<&str>) -> LayerFusion {
        LayerFusion {
            layer: "traversability".into(),
            variance_layer: variance_layer.map(str::to_owned),
            variance: 0.05,
            min_variance: 0.0,
        }
    }

    #[test]
    fn local_cells_land_on_the_right_global_cells() {
        let global_g = Geometry::new(0.1, 50, 40, Position::new(0.0, 0.0)).unwrap();
        let mut global = GridMap::new(global_g, &[]).unwrap();
        let local_g = Geometry::centered(0.1, 1.0, 1.0, Position::new(2.0, 1.5)).unwrap();
        let mut local = GridMap::new(local_g, &["traversability"]).unwrap();
        // Move the local map so its buffer wraps, then fill it with values that name the cell.
        local.move_to(Position::new(2.33, 1.71));
        let id = local.layer_id("traversability").unwrap();
        let lg = *local.geometry();
        for y in 0..lg.height {
            for x in 0..lg.width {
                let cell = [lg.origin_cell[0] + x as i64, lg.origin_cell[1] + y as i64];
                local.set(id, Index::new(x, y), (cell[0] * 100 + cell[1]) as f32 / 1e4);
            }
        }
        let stats = register(&mut global, &local, &[spec(None)], 0.0).unwrap();
        assert_eq!(stats.overlap_cells, 100);
        assert_eq!(stats.updates, 100);
        assert_eq!(stats.changed, 100);
        let g = global.layer_id("traversability").unwrap();
        let mut known = 0;
        for y in 0..40 {
            for x in 0..50 {
                let v = global.get(g, Index::new(x, y)).unwrap();
                if !v.is_nan() {
                    known += 1;
                    assert_eq!(v, (x as i64 * 100 + y as i64) as f32 / 1e4);
                }
            }
        }
        assert_eq!(known, 100);
        assert_eq!(
            global.at("traversability_variance", Index::new(20, 15)),
            Some(0.05)
        );
    }

    #[test]
    fn partial_overlap_is_clipped_and_variance_layers_are_used() {
        let global_g = Geometry::new(0.1, 10, 10, Position::new(0.0, 0.0)).unwrap();
        let mut global = GridMap::new(global_g, &[]).unwrap();
        let local_g = Geometry::new(0.1, 4, 4, Position::new(-0.2, 0.8)).unwrap();
        let mut local = GridMap::new(local_g, &["traversability", "tv"]).unwrap();
        let t = local.layer_id("traversability").unwrap();
        let v = local.layer_id("tv").unwrap();
        for y in 0..4 {
            for x in 0..4 {
                local.set(t, Index::new(x, y), 0.5);
                local.set(v, Index::new(x, y), 0.01);
            }
        }
        // Local x 2..4 and y 0..2 lie in the global map: 4 cells.
        let stats = register(&mut global, &local, &[spec(Some("tv"))], 0.0).unwrap();
        assert_eq!(stats.overlap_cells, 4);
        assert_eq!(global.at("traversability", Index::new(0, 8)), Some(0.5));
        assert_eq!(
            global.at("traversability_variance", Index::new(1, 9)),
            Some(0.01)
        );
        assert!(
            global
                .at("traversability", Index::new(2, 8))
                .unwrap()
                .is_nan()
        );
        // A second pass with the same values changes nothing beyond the threshold.
        let again = register(&mut global, &local, &[spec(Some("tv"))], 1e-6).unwrap();
        assert_eq!(again.changed, 0);
        assert_eq!(
            global.at("traversability_variance", Index::new(1, 9)),
            Some(0.005)
        );
        // Disjoint maps: nothing happens.
        let far = GridMap::new(
            Geometry::new(0.1, 4, 4, Position::new(5.0, 5.0)).unwrap(),
            &["traversability"],
        )
        .unwrap();
        assert_eq!(
            register(&mut global, &far, &[spec(None)], 0.0).unwrap(),
            RegistrationStats::default()
        );
    }

    #[test]
    fn a_probe_outranks_vision_and_min_variance_keeps_the_map_adaptable() {
        let g = Geometry::new(0.1, 1, 1, Position::new(0.0, 0.0)).unwrap();
        let mut global = GridMap::new(g, &[]).unwrap();
        let mut local = GridMap::new(g, &["traversability"]).unwrap();
        let t = local.layer_id("traversability").unwrap();
        let vision = LayerFusion {
            min_variance: 0.01,
            ..spec(None)
        };
        local.set(t, Index::new(0, 0), 0.8);
        for _ in 0..100 {
            register(&mut global, &local, std::slice::from_ref(&vision), 0.0).unwrap();
        }
        assert_eq!(
            global.at("traversability_variance", Index::new(0, 0)),
            Some(0.01)
        );
        // Now the probe says 0.16 with variance 1e-4: the fused value follows the probe.
        local.set(t, Index::new(0, 0), 0.16);
        let probe = LayerFusion {
            variance: 1e-4,
            ..vision
        };
        register(&mut global, &local, &[probe], 0.0).unwrap();
        let fused = global.at("traversability", Index::new(0, 0)).unwrap();
        assert!((fused - 0.16).abs() < 0.01, "{fused}");
    }

    #[test]
    fn resolution_mismatch_is_an_error() {
        let mut global =
            GridMap::new(Geometry::new(0.1, 4, 4, Position::default()).unwrap(), &[]).unwrap();
        let local =
            GridMap::new(Geometry::new(0.05, 4, 4, Position::default()).unwrap(), &[]).unwrap();
        assert!(matches!(
            register(&mut global, &local, &[], 0.0),
            Err(RegistrationError::ResolutionMismatch { .. })
        ));
    }
}
