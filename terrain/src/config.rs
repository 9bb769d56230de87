//! Every constant of the method in one configuration struct, loadable from TOML.
//!
//! The robot agent's and the base station's configuration files embed this as their `[terrain]`
//! table; every field has a default (method.md's), so a file names only what it changes.
//! Parsing takes the text, not a path: reading the file is the binaries' business.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::collapsibility::CollapsibilityConfig;
use crate::elevation::ElevationConfig;
use crate::planner::PlannerConfig;
use crate::regions::RegionConfig;
use crate::semantics::SemanticConfig;
use crate::slope::SlopeConfig;
use crate::step::StepConfig;
use crate::traversability::TraversabilityConfig;

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TerrainConfig {
    pub elevation: ElevationConfig,
    pub slope: SlopeConfig,
    pub step: StepConfig,
    pub semantics: SemanticConfig,
    pub collapsibility: CollapsibilityConfig,
    pub traversability: TraversabilityConfig,
    pub regions: RegionConfig,
    pub planner: PlannerConfig,
}

#[derive(Debug, Error)]
pub enum ConfigError {
    /// Not TOML, or a field of the wrong type or name (the TOML error says which, and where).
    #[error("invalid terrain configuration: {0}")]
    Parse(toml::de::Error),
    #[error("invalid terrain configuration: {field}: {reason}")]
    Invalid { field: String, reason: String },
    /// A `[planner]` constant out of its range (the planner's own check).
    #[error("invalid terrain configuration: planner: {0}")]
    Planner(crate::planner::PrepareError),
}

impl TerrainConfig {
    /// Parses and validates a TOML text.
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        let config: TerrainConfig = toml::from_str(text).map_err(ConfigError::Parse)?;
        config.validate()?;
        Ok(config)
    }

    /// The configuration as TOML, every field written out (a template for users).
    pub fn to_toml_string(&self) -> String {
        // Serialising plain numbers, strings and tables cannot fail.
        toml::to_string_pretty(self).unwrap_or_default()
    }

    /// Checks every constant against its meaning; the error names the field path.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let invalid = |field: &str, reason: String| ConfigError::Invalid {
            field: field.to_owned(),
            reason,
        };
        let positive = |field: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(invalid(
                    field,
                    format!("must be a positive number, got {v}"),
                ))
            }
        };
        let e = &self.elevation;
        positive("elevation.sensor_noise_per_m2", e.sensor_noise_per_m2)?;
        positive("elevation.min_variance_m2", e.min_variance_m2)?;
        positive("elevation.mahalanobis_gate", e.mahalanobis_gate)?;
        positive("elevation.max_range_m", e.max_range_m)?;
        if !(e.process_noise_m2_per_s.is_finite() && e.process_noise_m2_per_s >= 0.0) {
            return Err(invalid(
                "elevation.process_noise_m2_per_s",
                format!("must be >= 0, got {}", e.process_noise_m2_per_s),
            ));
        }
        if !(e.min_range_m >= 0.0 && e.min_range_m < e.max_range_m) {
            return Err(invalid(
                "elevation.min_range_m",
                format!(
                    "must be >= 0 and below max_range_m ({}), got {}",
                    e.max_range_m, e.min_range_m
                ),
            ));
        }
        positive("slope.window_radius_m", self.slope.window_radius_m)?;
        if self.slope.min_known_cells < 4 {
            return Err(invalid(
                "slope.min_known_cells",
                format!(
                    "a plane through fewer than 4 heights says nothing of roughness, got {}",
                    self.slope.min_known_cells
                ),
            ));
        }
        let s = &self.semantics;
        positive("semantics.hit_log_odds", s.hit_log_odds as f64)?;
        positive("semantics.miss_log_odds", s.miss_log_odds as f64)?;
        positive("semantics.max_log_odds", s.max_log_odds as f64)?;
        if !(s.known_probability > 0.5 && s.known_probability < 1.0) {
            return Err(invalid(
                "semantics.known_probability",
                format!("must lie in (0.5, 1), got {}", s.known_probability),
            ));
        }
        positive("collapsibility.f_hard_n", self.collapsibility.f_hard_n)?;
        positive(
            "collapsibility.filter_window_s",
            self.collapsibility.filter_window_s,
        )?;
        self.step.validate().map_err(|reason| {
            let field = reason.split_whitespace().next().unwrap_or("").to_owned();
            invalid(&format!("step.{field}"), reason)
        })?;
        self.traversability.validate().map_err(|reason| {
            let field = reason.split_whitespace().next().unwrap_or("").to_owned();
            invalid(&format!("traversability.{field}"), reason)
        })?;
        positive(
            "regions.max_region_area_m2",
            self.regions.max_region_area_m2,
        )?;
        positive(
            "regions.candidate_spacing_m",
            self.regions.candidate_spacing_m,
        )?;
        self.planner.validate().map_err(ConfigError::Planner)?;
        Ok(())
    }

    /// Tightens the method's limits to what the robot's body can stand: no slope at or above
    /// `max_slope_deg` is traversable (`c2`), and no ground whose probe reads less than
    /// `min_support_force_n` (the force at the probe's push below which a foot sinks), that is
    /// collapsibility above `1 - min_support_force_n / F_hard` (`C_max`). A limit the
    /// configuration sets tighter already stays. Returns what changed, for the log.
    pub fn cap_to_body(&mut self, max_slope_deg: f64, min_support_force_n: f64) -> Vec<String> {
        let mut changed = Vec::new();
        let t = &mut self.traversability;
        // (A margin for the degrees' round trip through radians: 30 deg comes back 29.999...)
        if max_slope_deg.is_finite()
            && max_slope_deg > 0.0
            && max_slope_deg < t.critical_slope_deg - 1e-9
        {
            changed.push(format!(
                "critical slope {:.1} -> {max_slope_deg:.1} deg (the body's limit)",
                t.critical_slope_deg
            ));
            t.critical_slope_deg = max_slope_deg;
        }
        let f_hard = self.collapsibility.f_hard_n;
        if min_support_force_n.is_finite() && min_support_force_n >= 0.0 && f_hard > 0.0 {
            let c_max = (1.0 - min_support_force_n / f_hard).clamp(0.0, 1.0);
            if c_max < t.max_collapsibility {
                changed.push(format!(
                    "C_max {:.2} -> {c_max:.2} (a foot needs a probe to read {min_support_force_n:.0} N \
                     of F_hard {f_hard:.0} N)",
                    t.max_collapsibility
                ));
                t.max_collapsibility = c_max;
            }
        }
        changed
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planner::Algorithm;

    #[test]
    fn the_body_tightens_slope_and_collapsibility_limits_never_loosens_them() {
        let mut c = TerrainConfig::default();
        // The default body (30 deg, 2500 N/m at a 0.02 m push: 50 N) changes nothing.
        assert!(c.cap_to_body(30.0, 50.0).is_empty());
        assert!(
            c.cap_to_body(30f64.to_radians().to_degrees(), 50.0)
                .is_empty()
        );
        assert_eq!(c, TerrainConfig::default());
        let changed = c.cap_to_body(15.0, 80.0);
        assert_eq!(changed.len(), 2, "{changed:?}");
        assert_eq!(c.traversability.critical_slope_deg, 15.0);
        assert!((c.traversability.max_collapsibility - 0.2).abs() < 1e-12);
        // A looser body keeps the tighter configuration.
        assert!(c.cap_to_body(40.0, 10.0).is_empty());
        assert_eq!(c.traversability.critical_slope_deg, 15.0);
        // Nonsense limits change nothing; a body no probe can satisfy allows C = 0 only.
        assert!(c.cap_to_body(f64::NAN, f64::NAN).is_empty());
        c.cap_to_body(15.0, 500.0);
        assert_eq!(c.traversability.max_collapsibility, 0.0);
        c.validate().unwrap();
    }

    #[test]
    fn empty_text_gives_the_method_defaults() {
        let c = TerrainConfig::from_toml_str("").unwrap();
        assert_eq!(c, TerrainConfig::default());
        assert_eq!(c.traversability.critical_roughness_m, 0.05);
        assert_eq!(c.traversability.critical_slope_deg, 30.0);
        assert_eq!(c.traversability.max_collapsibility, 0.5);
        assert_eq!(c.collapsibility.f_hard_n, 100.0);
        assert_eq!(c.planner.cost_weight_k, 3.0);
        assert_eq!(c.slope.window_radius_m, 0.15);
        assert_eq!(c.elevation.sensor_noise_per_m2, 0.01);
    }

    #[test]
    fn a_file_names_only_what_it_changes() {
        let c = TerrainConfig::from_toml_str(
            r#"
            [traversability]
            max_collapsibility = 0.3
            plants_score = 0.7

            [collapsibility]
            f_hard_n = 96.5

            [planner]
            algorithm = "a_star"
            "#,
        )
        .unwrap();
        assert_eq!(c.traversability.max_collapsibility, 0.3);
        assert_eq!(c.traversability.plants_score, 0.7);
        assert_eq!(c.traversability.water_score, 0.3);
        assert_eq!(c.collapsibility.f_hard_n, 96.5);
        assert_eq!(c.planner.algorithm, Algorithm::AStar);
    }

    #[test]
    fn the_written_template_reads_back() {
        let c = TerrainConfig::default();
        assert_eq!(
            TerrainConfig::from_toml_str(&c.to_toml_string()).unwrap(),
            c
        );
    }

    #[test]
    fn errors_name_the_field() {
        let check = |text: &str, expected: &str| {
            let err = TerrainConfig::from_toml_str(text).unwrap_err().to_string();
            assert!(
                err.contains(expected),
                "{err:?} should mention {expected:?}"
            );
        };
        check(
            "[traversability]\nmax_collapsibilty = 0.3",
            "max_collapsibilty",
        );
        check(
            "[traversability]\nmax_collapsibility = \"high\"",
            "max_collapsibility",
        );
        check(
            "[traversability]\nmax_collapsibility = 1.5",
            "traversability.max_collapsibility",
        );
        check(
            "[traversability]\nroughness_weight = 0.9",
            "traversability.roughness_weight",
        );
        check(
            "[collapsibility]\nf_hard_n = -1.0",
            "collapsibility.f_hard_n",
        );
        check(
            "[semantics]\nknown_probability = 0.4",
            "semantics.known_probability",
        );
        check("[planner]\ncost_weight_k = -2.0", "cost_weight_k");
        check("[elevation]\nmin_range_m = 9.0", "elevation.min_range_m");
        check("[wheels]\ncount = 4", "wheels");
    }
}
