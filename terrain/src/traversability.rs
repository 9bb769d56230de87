//! The hierarchical traversability of the paper's Algorithm 1 (method.md 3), per cell.
//!
//! ```text
//! if collapsibility C known:   T = 1 - C, and T = 0 if C > C_max
//! elif semantic class known:   T = fixed score of the class
//! else (geometry):             T = 0 if G1 > c1 or G2 > c2 or step > c3
//!                              else 1 - (w1 * G1 / c1 + w2 * G2 / c2)
//! ```
//!
//! The step `c3` is our addition (`crate::step`): an edge too low for the slope window to judge.
//!
//! Each cell also gets the variance of its value by the source that decided it (a probe, the
//! semantics, or the geometry), which the base station's Kalman registration weighs by
//! (method.md 4): a probe outranks vision.

use serde::{Deserialize, Serialize};

use crate::elevation::ELEVATION_VARIANCE;
use crate::grid_map::{GridMap, GridMapError};
use crate::semantics::{PLANTS, SemanticClass, WATER};
use crate::slope::{ROUGHNESS, SLOPE};
use crate::step::{STEP, STEP_UPPER};

pub const TRAVERSABILITY: &str = "traversability";
pub const TRAVERSABILITY_VARIANCE: &str = "traversability_variance";
/// Which branch of Algorithm 1 decided a cell, as [`Source`] codes (NaN: unknown).
pub const TRAVERSABILITY_SOURCE: &str = "traversability_source";
/// Collapsibility from probes, written by the probing planner (NaN: not probed).
pub const COLLAPSIBILITY: &str = "collapsibility";

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TraversabilityConfig {
    /// `c1`: roughness at and above which a cell is untraversable.
    pub critical_roughness_m: f64,
    /// `c2`: slope at and above which a cell is untraversable (degrees in the file).
    pub critical_slope_deg: f64,
    /// `c3` (ours, `crate::step`): a height step to a neighbouring cell above this, beyond the
    /// noise, makes the cell untraversable: the edge of a block too low for the slope window.
    pub critical_step_m: f64,
    /// `w1`, the weight of roughness; `w1 + w2 = 1`.
    pub roughness_weight: f64,
    /// `w2`, the weight of slope.
    pub slope_weight: f64,
    /// `C_max`: the robot's capability; ground more collapsible than this is untraversable.
    pub max_collapsibility: f64,
    pub plants_score: f64,
    pub water_score: f64,
    /// Measurement variance of a probed cell's traversability.
    pub probe_variance: f64,
    /// Measurement variance of a semantically scored cell's traversability.
    pub semantic_variance: f64,
    /// Geometry: the variance is the elevation variance scaled by `1 / c1^2` (the value moves by
    /// about `dz / c1` when a height moves by `dz`), never below this floor.
    pub geometry_min_variance: f64,
    /// Geometry that passes only because the heights' noise hides whether a step above `c3`
    /// is there (`crate::step::STEP_UPPER` above `c3`, the step itself not): a far view of a
    /// low log. Its value is kept (the local map has nothing better), but with this variance,
    /// so that in the global map it fills a cell nothing else spoke for and never dilutes a
    /// nearer view that saw the step (ours; without it, a log seen at 0 from 1 m rose to
    /// 0.06-0.2 in the global map over the views from 3 m, and the planner led along it).
    pub undecided_step_variance: f64,
}

impl Default for TraversabilityConfig {
    fn default() -> Self {
        Self {
            critical_roughness_m: 0.05,
            critical_slope_deg: 30.0,
            critical_step_m: 0.08,
            roughness_weight: 0.5,
            slope_weight: 0.5,
            max_collapsibility: 0.5,
            plants_score: 0.8,
            water_score: 0.3,
            probe_variance: 1e-4,
            semantic_variance: 0.05,
            geometry_min_variance: 1e-3,
            undecided_step_variance: 1e4,
        }
    }
}

/// Which branch of Algorithm 1 decided a cell.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    Geometry = 0,
    Semantic = 1,
    Probe = 2,
}

impl Source {
    pub fn code(self) -> f32 {
        self as u8 as f32
    }

    pub fn from_code(code: f32) -> Option<Source> {
        match code {
            0.0 => Some(Source::Geometry),
            1.0 => Some(Source::Semantic),
            2.0 => Some(Source::Probe),
            _ => None,
        }
    }
}

/// The paper's colour bands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Band {
    /// `T = 1`, green.
    Traversable,
    /// `0.5 < T < 1`, dark green.
    SemiTraversable,
    /// `0 < T <= 0.5`, brown.
    SemiUntraversable,
    /// `T = 0`, red.
    Untraversable,
}

impl Band {
    pub fn of(t: f64) -> Option<Band> {
        if t.is_nan() {
            None
        } else if t >= 1.0 {
            Some(Band::Traversable)
        } else if t > 0.5 {
            Some(Band::SemiTraversable)
        } else if t > 0.0 {
            Some(Band::SemiUntraversable)
        } else {
            Some(Band::Untraversable)
        }
    }

    /// The band's colour in the paper's figures (and the console's, the recording's and
    /// `robot-agent analyze`'s previews).
    pub fn rgb(self) -> [u8; 3] {
        match self {
            Band::Traversable => [60, 220, 60],
            Band::SemiTraversable => [30, 120, 50],
            Band::SemiUntraversable => [140, 90, 40],
            Band::Untraversable => [220, 30, 30],
        }
    }

    /// The colour of a score; unknown (NaN) is grey.
    pub fn rgb_of(t: f32) -> [u8; 3] {
        Band::of(f64::from(t)).map_or([128, 128, 128], Band::rgb)
    }
}

/// One cell's inputs. NaN means unknown for every field.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CellInputs {
    pub collapsibility: f64,
    pub semantic: Option<SemanticClass>,
    pub roughness_m: f64,
    pub slope_rad: f64,
    /// The cell's height step (`crate::step`); NaN: none judged.
    pub step_m: f64,
    /// The largest step its heights' noise leaves possible (`crate::step::STEP_UPPER`).
    pub step_upper_m: f64,
    pub elevation_variance_m2: f64,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CellTraversability {
    pub value: f64,
    pub variance: f64,
    pub source: Source,
}

impl TraversabilityConfig {
    /// Algorithm 1 for one cell; `None` when nothing is known of it.
    pub fn cell(&self, input: &CellInputs) -> Option<CellTraversability> {
        if input.collapsibility.is_finite() {
            let c = input.collapsibility.clamp(0.0, 1.0);
            let value = if c > self.max_collapsibility {
                0.0
            } else {
                1.0 - c
            };
            return Some(CellTraversability {
                value,
                variance: self.probe_variance,
                source: Source::Probe,
            });
        }
        if let Some(class) = input.semantic {
            let value = match class {
                SemanticClass::Plants => self.plants_score,
                SemanticClass::Water => self.water_score,
            };
            return Some(CellTraversability {
                value,
                variance: self.semantic_variance,
                source: Source::Semantic,
            });
        }
        if !(input.roughness_m.is_finite() && input.slope_rad.is_finite()) {
            return None;
        }
        let g1 = input.roughness_m / self.critical_roughness_m;
        let g2 = input.slope_rad / self.critical_slope_deg.to_radians();
        let value = if g1 > 1.0 || g2 > 1.0 || input.step_m > self.critical_step_m {
            0.0
        } else {
            (1.0 - (self.roughness_weight * g1 + self.slope_weight * g2)).clamp(0.0, 1.0)
        };
        let c1 = self.critical_roughness_m;
        let variance = if value > 0.0 && input.step_upper_m > self.critical_step_m {
            self.undecided_step_variance
        } else if input.elevation_variance_m2.is_finite() {
            (input.elevation_variance_m2 / (c1 * c1)).max(self.geometry_min_variance)
        } else {
            self.geometry_min_variance
        };
        Some(CellTraversability {
            value,
            variance,
            source: Source::Geometry,
        })
    }

    /// Checks every constant; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("{name} must be a positive number, got {v}"))
            }
        };
        let unit = |name: &str, v: f64| {
            if (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err(format!("{name} must lie in [0, 1], got {v}"))
            }
        };
        positive("critical_roughness_m", self.critical_roughness_m)?;
        positive("critical_slope_deg", self.critical_slope_deg)?;
        positive("critical_step_m", self.critical_step_m)?;
        unit("roughness_weight", self.roughness_weight)?;
        unit("slope_weight", self.slope_weight)?;
        if (self.roughness_weight + self.slope_weight - 1.0).abs() > 1e-6 {
            return Err(format!(
                "roughness_weight + slope_weight must be 1, got {} + {}",
                self.roughness_weight, self.slope_weight
            ));
        }
        unit("max_collapsibility", self.max_collapsibility)?;
        unit("plants_score", self.plants_score)?;
        unit("water_score", self.water_score)?;
        positive("probe_variance", self.probe_variance)?;
        positive("semantic_variance", self.semantic_variance)?;
        positive("geometry_min_variance", self.geometry_min_variance)?;
        positive("undecided_step_variance", self.undecided_step_variance)?;
        Ok(())
    }

    /// Writes the `traversability`, `traversability_variance` and `traversability_source`
    /// layers of `map` from whichever of `collapsibility`, `plants`, `water`, `roughness`,
    /// `slope`, `step`, `step_upper` and `elevation_variance` it has (a missing layer reads as unknown).
    pub fn update_map(
        &self,
        map: &mut GridMap,
        known_probability: f32,
    ) -> Result<(), GridMapError> {
        let t_id = map.ensure_layer(TRAVERSABILITY);
        let v_id = map.ensure_layer(TRAVERSABILITY_VARIANCE);
        let s_id = map.ensure_layer(TRAVERSABILITY_SOURCE);
        let n = map.geometry().len();
        let mut t = vec![f32::NAN; n];
        let mut var = vec![f32::NAN; n];
        let mut src = vec![f32::NAN; n];
        {
            // Every layer is read in storage order; the outputs are in storage order too. A
            // missing layer reads as all unknown, so the loop below has no per-cell lookups:
            // this is Algorithm 1 of `cell`, written out in f32 for speed (the unit tests check
            // `cell`, and `update_map_matches_cell` checks that the two agree).
            let unknown = vec![f32::NAN; n];
            let layer = |name: &str| {
                map.layer_id(name)
                    .map_or(unknown.as_slice(), |id| map.storage(id))
            };
            let collapsibility = layer(COLLAPSIBILITY);
            let plants = layer(PLANTS);
            let water = layer(WATER);
            let roughness = layer(ROUGHNESS);
            let slope = layer(SLOPE);
            let step = layer(STEP);
            let step_upper = layer(STEP_UPPER);
            let elevation_variance = layer(ELEVATION_VARIANCE);
            let c_max = self.max_collapsibility as f32;
            let inv_c1 = (1.0 / self.critical_roughness_m) as f32;
            let inv_c2 = (1.0 / self.critical_slope_deg.to_radians()) as f32;
            let c3 = self.critical_step_m as f32;
            let (w1, w2) = (self.roughness_weight as f32, self.slope_weight as f32);
            let inv_c1_sq = inv_c1 * inv_c1;
            let geo_min = self.geometry_min_variance as f32;
            let undecided_var = self.undecided_step_variance as f32;
            let (probe_var, sem_var) = (self.probe_variance as f32, self.semantic_variance as f32);
            let (plants_score, water_score) = (self.plants_score as f32, self.water_score as f32);
            for i in 0..n {
                let c = collapsibility[i];
                if c.is_finite() {
                    let c = c.clamp(0.0, 1.0);
                    t[i] = if c > c_max { 0.0 } else { 1.0 - c };
                    var[i] = probe_var;
                    src[i] = Source::Probe.code();
                    continue;
                }
                let (p, w) = (plants[i], water[i]);
                if p >= known_probability || w >= known_probability {
                    let water_wins = w >= known_probability && !(p >= known_probability && p >= w);
                    t[i] = if water_wins {
                        water_score
                    } else {
                        plants_score
                    };
                    var[i] = sem_var;
                    src[i] = Source::Semantic.code();
                    continue;
                }
                let (g1, g2) = (roughness[i] * inv_c1, slope[i] * inv_c2);
                if !(g1.is_finite() && g2.is_finite()) {
                    continue;
                }
                t[i] = if g1 > 1.0 || g2 > 1.0 || step[i] > c3 {
                    0.0
                } else {
                    (1.0 - (w1 * g1 + w2 * g2)).clamp(0.0, 1.0)
                };
                let ev = elevation_variance[i];
                var[i] = if t[i] > 0.0 && step_upper[i] > c3 {
                    undecided_var
                } else if ev.is_finite() {
                    (ev * inv_c1_sq).max(geo_min)
                } else {
                    geo_min
                };
                src[i] = Source::Geometry.code();
            }
        }
        map.storage_mut(t_id).copy_from_slice(&t);
        map.storage_mut(v_id).copy_from_slice(&var);
        map.storage_mut(s_id).copy_from_slice(&src);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::semantics::known_class;

    fn inputs() -> CellInputs {
        CellInputs {
            collapsibility: f64::NAN,
            semantic: None,
            roughness_m: f64::NAN,
            slope_rad: f64::NAN,
            step_m: f64::NAN,
            step_upper_m: f64::NAN,
            elevation_variance_m2: f64::NAN,
        }
    }

    fn value(input: CellInputs) -> Option<(f64, Source)> {
        TraversabilityConfig::default()
            .cell(&input)
            .map(|c| (c.value, c.source))
    }

    fn close(got: Option<(f64, Source)>, expected: f64, source: Source) {
        let (v, s) = got.expect("a value");
        assert!((v - expected).abs() < 1e-9, "{v} != {expected}");
        assert_eq!(s, source);
    }

    #[test]
    fn branch_collapsibility_known() {
        // Soft but within capability: T = 1 - C.
        close(
            value(CellInputs {
                collapsibility: 0.3,
                ..inputs()
            }),
            0.7,
            Source::Probe,
        );
        close(
            value(CellInputs {
                collapsibility: 0.5,
                ..inputs()
            }),
            0.5,
            Source::Probe,
        );
        // Beyond C_max = 0.5: untraversable.
        close(
            value(CellInputs {
                collapsibility: 0.84,
                ..inputs()
            }),
            0.0,
            Source::Probe,
        );
        // Hard ground under plants on a rough patch: the probe wins over semantics and geometry.
        close(
            value(CellInputs {
                collapsibility: 0.0,
                semantic: Some(SemanticClass::Plants),
                roughness_m: 0.2,
                slope_rad: 1.0,
                ..inputs()
            }),
            1.0,
            Source::Probe,
        );
    }

    #[test]
    fn branch_semantic_known() {
        close(
            value(CellInputs {
                semantic: Some(SemanticClass::Plants),
                ..inputs()
            }),
            0.8,
            Source::Semantic,
        );
        close(
            value(CellInputs {
                semantic: Some(SemanticClass::Water),
                roughness_m: 0.0,
                slope_rad: 0.0,
                ..inputs()
            }),
            0.3,
            Source::Semantic,
        );
    }

    #[test]
    fn branch_geometry() {
        let deg = |d: f64| d.to_radians();
        // Flat and smooth: 1.
        close(
            value(CellInputs {
                roughness_m: 0.0,
                slope_rad: 0.0,
                ..inputs()
            }),
            1.0,
            Source::Geometry,
        );
        // 1 - (0.5 * 0.02 / 0.05 + 0.5 * 15 / 30) = 1 - (0.2 + 0.25) = 0.55.
        close(
            value(CellInputs {
                roughness_m: 0.02,
                slope_rad: deg(15.0),
                ..inputs()
            }),
            0.55,
            Source::Geometry,
        );
        // Exactly at the critical values: not above, so the weighted formula gives 0.
        close(
            value(CellInputs {
                roughness_m: 0.05,
                slope_rad: deg(30.0) - 1e-12,
                ..inputs()
            }),
            0.0,
            Source::Geometry,
        );
        // Too rough, or too steep, alone is enough.
        close(
            value(CellInputs {
                roughness_m: 0.051,
                slope_rad: 0.0,
                ..inputs()
            }),
            0.0,
            Source::Geometry,
        );
        close(
            value(CellInputs {
                roughness_m: 0.0,
                slope_rad: deg(31.0),
                ..inputs()
            }),
            0.0,
            Source::Geometry,
        );
        // A step above c3 (0.08 m) alone is enough; below it, or none judged, the formula.
        close(
            value(CellInputs {
                roughness_m: 0.0,
                slope_rad: 0.0,
                step_m: 0.09,
                ..inputs()
            }),
            0.0,
            Source::Geometry,
        );
        for step_m in [0.07, f64::NAN] {
            close(
                value(CellInputs {
                    roughness_m: 0.0,
                    slope_rad: 0.0,
                    step_m,
                    ..inputs()
                }),
                1.0,
                Source::Geometry,
            );
        }
        // Nothing known: nothing said.
        assert_eq!(value(inputs()), None);
        assert_eq!(
            value(CellInputs {
                roughness_m: 0.01,
                ..inputs()
            }),
            None
        );
    }

    #[test]
    fn variances_rank_probe_over_geometry_over_semantics() {
        let cfg = TraversabilityConfig::default();
        let probe = cfg
            .cell(&CellInputs {
                collapsibility: 0.1,
                ..inputs()
            })
            .unwrap();
        let sem = cfg
            .cell(&CellInputs {
                semantic: Some(SemanticClass::Plants),
                ..inputs()
            })
            .unwrap();
        let geo = cfg
            .cell(&CellInputs {
                roughness_m: 0.0,
                slope_rad: 0.0,
                elevation_variance_m2: 1e-4,
                ..inputs()
            })
            .unwrap();
        assert!((geo.variance - 0.04).abs() < 1e-12);
        assert!(probe.variance < geo.variance && geo.variance < sem.variance);
        // A view whose noise cannot rule out a step above c3 keeps its value, with the
        // undecided variance; one that saw the step says 0 with its usual variance.
        let undecided = cfg
            .cell(&CellInputs {
                roughness_m: 0.0,
                slope_rad: 0.0,
                elevation_variance_m2: 1e-4,
                step_m: 0.02,
                step_upper_m: 0.1,
                ..inputs()
            })
            .unwrap();
        assert_eq!(undecided.value, 1.0);
        assert_eq!(undecided.variance, cfg.undecided_step_variance);
        let seen = cfg
            .cell(&CellInputs {
                roughness_m: 0.0,
                slope_rad: 0.0,
                elevation_variance_m2: 1e-4,
                step_m: 0.09,
                step_upper_m: 0.1,
                ..inputs()
            })
            .unwrap();
        assert_eq!(seen.value, 0.0);
        assert!((seen.variance - 0.04).abs() < 1e-12);
    }

    #[test]
    fn far_views_that_cannot_see_a_step_do_not_dilute_a_near_view_that_did() {
        use crate::config::TerrainConfig;
        use crate::elevation::ELEVATION;
        use crate::grid_map::{Geometry, GridMap, Index, Position};
        use crate::registration::{LayerFusion, register};
        use crate::slope::SlopeEstimator;
        // A log 0.1 m high across a 2 x 1 m strip, seen from near (sigma 3 mm) and from far
        // (sigma 3 cm: the step is within the noise), through the real step and slope code
        // into a global map with the base station's fusion of traversability.
        let terrain = TerrainConfig::default();
        let g = Geometry::new(0.05, 40, 20, Position::default()).unwrap();
        let view = |sigma: f32| {
            let mut map = GridMap::new(g, &[ELEVATION, ELEVATION_VARIANCE]).unwrap();
            let mut heights = vec![0.0_f32; 40 * 20];
            for y in 0..20 {
                for x in 0..40 {
                    let z = if (20..26).contains(&x) { 0.1 } else { 0.0 };
                    heights[y * 40 + x] = z;
                    map.set_by_name(ELEVATION, Index::new(x, y), z).unwrap();
                    map.set_by_name(ELEVATION_VARIANCE, Index::new(x, y), sigma * sigma)
                        .unwrap();
                }
            }
            SlopeEstimator::new(terrain.slope.clone())
                .update(&mut map)
                .unwrap();
            let canopy = vec![false; 40 * 20];
            terrain
                .step
                .update_map(&mut map, &heights, &canopy)
                .unwrap();
            terrain.traversability.update_map(&mut map, 0.7).unwrap();
            map
        };
        let (near, far) = (view(0.003), view(0.03));
        let edge = Index::new(19, 10);
        assert_eq!(
            near.at(TRAVERSABILITY, edge),
            Some(0.0),
            "the near view sees the step"
        );
        let far_t = far.at(TRAVERSABILITY, edge).unwrap();
        assert!(far_t > 0.05, "the far view cannot: {far_t}");
        let fusion = [LayerFusion {
            layer: TRAVERSABILITY.into(),
            variance_layer: Some(TRAVERSABILITY_VARIANCE.into()),
            variance: terrain.traversability.semantic_variance as f32,
            min_variance: terrain.traversability.geometry_min_variance as f32,
        }];
        let mut global = GridMap::new(g, &[]).unwrap();
        // Far views first (the robot walking up), then near ones, then far ones again (the
        // robot walking away along the log), as in the low-log scenario.
        for map in std::iter::repeat_n(&far, 50)
            .chain(std::iter::repeat_n(&near, 5))
            .chain(std::iter::repeat_n(&far, 500))
        {
            register(&mut global, map, &fusion, 0.01).unwrap();
        }
        let fused = global.at(TRAVERSABILITY, edge).unwrap();
        assert!(
            fused < 0.01,
            "the planner's impassable threshold is 0.05: {fused}"
        );
        // Where no near view ever came, the far views still fill the cell.
        let mut far_only = GridMap::new(g, &[]).unwrap();
        register(&mut far_only, &far, &fusion, 0.01).unwrap();
        assert!((far_only.at(TRAVERSABILITY, edge).unwrap() - far_t).abs() < 1e-6);
    }

    #[test]
    fn update_map_matches_cell() {
        use crate::grid_map::{Geometry, GridMap, Index, Position};
        let cfg = TraversabilityConfig::default();
        let names = [
            COLLAPSIBILITY,
            PLANTS,
            WATER,
            ROUGHNESS,
            SLOPE,
            ELEVATION_VARIANCE,
            STEP,
            STEP_UPPER,
        ];
        let nan = f32::NAN;
        let cases: [[f32; 8]; 11] = [
            [0.3, nan, nan, 0.01, 0.1, 1e-4, 0.0, 0.2],
            [0.9, 0.9, nan, 0.01, 0.1, 1e-4, 0.5, 0.6],
            [nan, 0.9, 0.8, 0.2, 1.0, 1e-4, 0.5, 0.6],
            [nan, 0.75, 0.8, 0.0, 0.0, 1e-4, nan, nan],
            [nan, 0.1, 0.1, 0.02, 0.26, 1e-4, 0.01, 0.03],
            [nan, nan, nan, 0.06, 0.0, nan, nan, nan],
            [nan, nan, nan, nan, 0.1, 1e-4, 0.0, 0.0],
            [nan, nan, nan, 0.01, 0.1, 1e-4, 0.09, 0.1],
            [nan, nan, nan, 0.01, 0.1, 1e-4, 0.07, 0.075],
            // Undecided: the noise leaves a step above c3 possible.
            [nan, nan, nan, 0.01, 0.1, 1e-4, 0.03, 0.12],
            // ... but a steep slope has decided already.
            [nan, nan, nan, 0.01, 0.6, 1e-4, 0.03, 0.12],
        ];
        let g = Geometry::new(0.1, cases.len(), 1, Position::default()).unwrap();
        let mut map = GridMap::new(g, &names).unwrap();
        for (x, case) in cases.iter().enumerate() {
            for (name, v) in names.iter().zip(case) {
                map.set_by_name(name, Index::new(x, 0), *v).unwrap();
            }
        }
        cfg.update_map(&mut map, 0.7).unwrap();
        for (x, case) in cases.iter().enumerate() {
            let expected = cfg.cell(&CellInputs {
                collapsibility: case[0] as f64,
                semantic: known_class(case[1], case[2], 0.7),
                roughness_m: case[3] as f64,
                slope_rad: case[4] as f64,
                elevation_variance_m2: case[5] as f64,
                step_m: case[6] as f64,
                step_upper_m: case[7] as f64,
            });
            let got = map.at(TRAVERSABILITY, Index::new(x, 0)).unwrap();
            match expected {
                Some(e) => {
                    assert!(
                        (got as f64 - e.value).abs() < 1e-5,
                        "case {x}: {got} vs {}",
                        e.value
                    );
                    let v = map.at(TRAVERSABILITY_VARIANCE, Index::new(x, 0)).unwrap();
                    assert!(
                        (v as f64 - e.variance).abs() < 1e-6 * (1.0 + e.variance),
                        "case {x}"
                    );
                    let s = map.at(TRAVERSABILITY_SOURCE, Index::new(x, 0)).unwrap();
                    assert_eq!(Source::from_code(s), Some(e.source), "case {x}");
                }
                None => assert!(got.is_nan(), "case {x}: {got}"),
            }
        }
    }

    #[test]
    fn bands_follow_the_paper() {
        assert_eq!(Band::of(1.0), Some(Band::Traversable));
        assert_eq!(Band::of(0.8), Some(Band::SemiTraversable));
        assert_eq!(Band::of(0.5), Some(Band::SemiUntraversable));
        assert_eq!(Band::of(0.01), Some(Band::SemiUntraversable));
        assert_eq!(Band::of(0.0), Some(Band::Untraversable));
        assert_eq!(Band::of(f64::NAN), None);
    }

    #[test]
    fn validation_names_the_field() {
        let ok = TraversabilityConfig::default();
        assert!(ok.validate().is_ok());
        let bad = TraversabilityConfig {
            roughness_weight: 0.7,
            ..ok.clone()
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .contains("roughness_weight + slope_weight")
        );
        let bad = TraversabilityConfig {
            max_collapsibility: 1.5,
            ..ok.clone()
        };
        assert!(bad.validate().unwrap_err().contains("max_collapsibility"));
        let bad = TraversabilityConfig {
            critical_slope_deg: -1.0,
            ..ok
        };
        assert!(bad.validate().unwrap_err().contains("critical_slope_deg"));
    }
}
