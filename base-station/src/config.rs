//! The base station's configuration: one TOML file, every field with a default.
//!
//! ```toml
//! [terrain]            # terrain::config::TerrainConfig: every constant of the method
//! [map]                # the global map: origin_m, size_m, resolution_m, fusion
//! [mission]            # approval policy and its timeout
//! [zenoh]              # mode, endpoints, scouting
//! [http]               # bind address and access token
//! [persist]            # where the global map is saved, and how often
//! ```

use std::net::SocketAddr;

use serde::{Deserialize, Serialize};
use terrain::config::TerrainConfig;
use terrain::registration::LayerFusion;

/// The most cells a global map holds (4000 x 4000: 200 m square at 0.05 m; each cell carries
/// about 16 layers of 4 bytes).
pub const MAX_MAP_CELLS: f64 = 16.0e6;

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BaseConfig {
    pub terrain: TerrainConfig,
    pub map: MapConfig,
    pub mission: MissionConfig,
    pub zenoh: ZenohConfig,
    pub http: HttpConfig,
    pub persist: PersistConfig,
}

/// What is wrong with a base-station configuration; every variant names the field.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// Not TOML, or a field of the wrong type or name (the TOML error says which, and where).
    #[error("invalid base-station configuration: {0}")]
    Parse(toml::de::Error),
    /// A `[terrain]` constant out of its range.
    #[error(transparent)]
    Terrain(#[from] terrain::config::ConfigError),
    /// A field outside `[terrain]` out of its range.
    #[error("{field} {reason}")]
    Invalid { field: &'static str, reason: String },
}

fn invalid(field: &'static str, reason: String) -> ConfigError {
    ConfigError::Invalid { field, reason }
}

impl BaseConfig {
    /// Parses and validates a TOML text; errors name the field.
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        let config: BaseConfig = toml::from_str(text).map_err(ConfigError::Parse)?;
        config.validate()?;
        Ok(config)
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        self.terrain.validate()?;
        self.map.validate()?;
        self.mission.validate()?;
        self.persist.validate()?;
        Ok(())
    }
}

/// The global map: a fixed grid in the world frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MapConfig {
    /// The world position of the map's lower-left corner, in metres.
    pub origin_m: [f64; 2],
    /// Width and height in metres.
    pub size_m: [f64; 2],
    pub resolution_m: f64,
    /// Planning margin around the known cells, the start and the goal (see `planning.rs`).
    pub planning_margin_m: f64,
    /// A fused cell counts as "changed" (for replanning other robots) when its planning score
    /// moves by more than this.
    pub change_threshold: f32,
    /// The most cells a local map may have; a larger one is refused.
    pub max_local_cells: usize,
    /// How each layer is fused (method.md 4). `None`: the defaults of [`default_fusion`], from
    /// the `[terrain]` constants.
    pub fusion: Option<Vec<LayerFusion>>,
    /// Unprobed ground of a questionable class within this distance of a probe that found it
    /// collapsing (and nearer that probe than any probe of the class that held) is ground the
    /// planner avoids while any other path exists (`GlobalMap::preferred`); 0 turns it off.
    pub likely_collapse_radius_m: f64,
}

impl Default for MapConfig {
    fn default() -> Self {
        Self {
            origin_m: [-30.0, -30.0],
            size_m: [60.0, 60.0],
            resolution_m: 0.05,
            planning_margin_m: 3.0,
            change_threshold: 0.05,
            // 25 x 25 m at 0.05 m: three times the agent's 8 x 8 m local map on a side.
            max_local_cells: 500 * 500,
            fusion: None,
            likely_collapse_radius_m: 2.0,
        }
    }
}

impl MapConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        let positive = |field: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(invalid(
                    field,
                    format!("must be a positive number, got {v}"),
                ))
            }
        };
        positive("map.resolution_m", self.resolution_m)?;
        positive("map.size_m[0]", self.size_m[0])?;
        positive("map.size_m[1]", self.size_m[1])?;
        if !(self.origin_m[0].is_finite() && self.origin_m[1].is_finite()) {
            return Err(invalid(
                "map.origin_m",
                format!("must be finite, got {:?}", self.origin_m),
            ));
        }
        if !(self.planning_margin_m.is_finite() && self.planning_margin_m >= 0.0) {
            return Err(invalid(
                "map.planning_margin_m",
                format!("must be >= 0, got {}", self.planning_margin_m),
            ));
        }
        if !(self.likely_collapse_radius_m.is_finite()
            && (0.0..=20.0).contains(&self.likely_collapse_radius_m))
        {
            return Err(invalid(
                "map.likely_collapse_radius_m",
                format!(
                    "must be in [0, 20] m, got {}",
                    self.likely_collapse_radius_m
                ),
            ));
        }
        let cells = (self.size_m[0] / self.resolution_m) * (self.size_m[1] / self.resolution_m);
        if cells > MAX_MAP_CELLS {
            return Err(invalid(
                "map.size_m",
                format!(
                    "makes {cells} cells at map.resolution_m; at most 16 million (4000 x 4000) \
                     are supported"
                ),
            ));
        }
        Ok(())
    }

    /// The fusion table in effect.
    pub fn fusion(&self, terrain: &TerrainConfig) -> Vec<LayerFusion> {
        self.fusion
            .clone()
            .unwrap_or_else(|| default_fusion(terrain))
    }
}

/// The layers of the agent's local map that the base fuses, and their measurement variances.
///
/// Geometry and traversability carry per-cell variance layers; semantics and collapsibility use
/// the `[terrain.traversability]` constants, the probe's far smaller than the semantic one, so a
/// probe outranks vision. Each `min_variance` keeps the fused value able to follow a changed
/// world: a probed cell that vision has seen a hundred times must still move for a new probe.
pub fn default_fusion(terrain: &TerrainConfig) -> Vec<LayerFusion> {
    let t = &terrain.traversability;
    let e = &terrain.elevation;
    let fusion =
        |layer: &str, variance_layer: Option<&str>, variance: f64, min_variance: f64| LayerFusion {
            layer: layer.to_owned(),
            variance_layer: variance_layer.map(str::to_owned),
            variance: variance as f32,
            min_variance: min_variance as f32,
        };
    use terrain::elevation::{ELEVATION, ELEVATION_VARIANCE};
    use terrain::semantics::{PLANTS, WATER};
    use terrain::slope::{ROUGHNESS, SLOPE};
    use terrain::step::STEP;
    use terrain::traversability::{COLLAPSIBILITY, TRAVERSABILITY, TRAVERSABILITY_VARIANCE};
    vec![
        fusion(
            TRAVERSABILITY,
            Some(TRAVERSABILITY_VARIANCE),
            t.semantic_variance,
            t.geometry_min_variance,
        ),
        fusion(
            ELEVATION,
            Some(ELEVATION_VARIANCE),
            e.min_variance_m2,
            e.min_variance_m2,
        ),
        fusion(PLANTS, None, t.semantic_variance, t.semantic_variance * 0.1),
        fusion(WATER, None, t.semantic_variance, t.semantic_variance * 0.1),
        fusion(
            COLLAPSIBILITY,
            Some(protocol::map::layer_names::COLLAPSIBILITY_VARIANCE),
            t.probe_variance,
            t.probe_variance,
        ),
        // Slope and roughness travel without variances; a constant of the order of the
        // geometry floor lets the fused value follow the newest frames.
        fusion(SLOPE, None, 1e-3, 1e-4),
        fusion(ROUGHNESS, None, 1e-5, 1e-6),
        // The height step too (metres, like the elevation), for the console: traversability
        // carries its verdict already.
        fusion(STEP, None, 1e-3, 1e-4),
    ]
}

/// Who decides on a probe request.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolicyMode {
    /// The base approves every request at once.
    Auto,
    /// The operator decides; no answer within the timeout is a denial.
    Ask,
    /// The base denies every request at once (no probing today: the robot avoids questionable
    /// ground as if nothing held there).
    Deny,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MissionConfig {
    pub approval: PolicyMode,
    /// Mission seconds (the robot's clock) that a request waits for the operator.
    pub timeout_s: f64,
}

impl Default for MissionConfig {
    fn default() -> Self {
        Self {
            approval: PolicyMode::Ask,
            timeout_s: 30.0,
        }
    }
}

/// The longest approval timeout accepted: a day.
pub const MAX_TIMEOUT_S: f64 = 86_400.0;

impl MissionConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !(self.timeout_s.is_finite() && self.timeout_s >= 0.0 && self.timeout_s <= MAX_TIMEOUT_S)
        {
            return Err(invalid(
                "mission.timeout_s",
                format!("must be in [0, {MAX_TIMEOUT_S}] s, got {}", self.timeout_s),
            ));
        }
        Ok(())
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ZenohConfig {
    /// `peer` (default), `client` or `router`.
    pub mode: String,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447`.
    pub listen: Vec<String>,
    /// Endpoints to connect to, e.g. `tcp/192.168.1.20:7447`.
    pub connect: Vec<String>,
    /// UDP multicast scouting. Off by default: it makes parallel test runs find each other and
    /// wanders across the operator's network; robots are reached through explicit endpoints.
    pub multicast_scouting: bool,
    /// A Zenoh JSON5 configuration file (TLS, user/password, access control; see
    /// docs/field-security.md) applied first; the fields above override it.
    pub config_file: Option<std::path::PathBuf>,
}

impl Default for ZenohConfig {
    fn default() -> Self {
        Self {
            mode: "peer".to_owned(),
            listen: vec!["tcp/0.0.0.0:7447".to_owned()],
            connect: Vec::new(),
            multicast_scouting: false,
            config_file: None,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HttpConfig {
    pub bind: SocketAddr,
    /// Required when `bind` is not a loopback address.
    pub token: Option<String>,
}

impl Default for HttpConfig {
    fn default() -> Self {
        Self {
            bind: SocketAddr::from(([127, 0, 0, 1], 8080)),
            token: None,
        }
    }
}

/// Where the global map is saved (see `persist.rs`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PersistConfig {
    /// The folder of `global_map.npz`, `global_map.yaml` and `global_map.pgm` (relative paths
    /// from the working directory).
    pub dir: std::path::PathBuf,
    /// Seconds (wall clock) between two snapshots while the map changes; 0 turns them off
    /// (saves on demand and on shutdown remain).
    pub snapshot_interval_s: f64,
}

impl Default for PersistConfig {
    fn default() -> Self {
        Self {
            dir: "terraprobe-maps".into(),
            snapshot_interval_s: 10.0,
        }
    }
}

impl PersistConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !(self.snapshot_interval_s.is_finite() && self.snapshot_interval_s >= 0.0) {
            return Err(invalid(
                "persist.snapshot_interval_s",
                format!("must be >= 0 s, got {}", self.snapshot_interval_s),
            ));
        }
        if self.dir.as_os_str().is_empty() {
            return Err(invalid("persist.dir", "must not be empty".to_owned()));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_configuration_error_names_its_field_and_keeps_its_kind() {
        let err = BaseConfig::from_toml_str("[map]\nresolution_m = 0.0\n").unwrap_err();
        assert!(
            matches!(
                err,
                ConfigError::Invalid {
                    field: "map.resolution_m",
                    ..
                }
            ),
            "{err:?}"
        );
        assert_eq!(
            err.to_string(),
            "map.resolution_m must be a positive number, got 0"
        );
        // A terrain constant: the terrain crate's own error, unchanged.
        let err = BaseConfig::from_toml_str("[terrain.planner]\ninflation_radius_m = -1.0\n")
            .unwrap_err();
        assert!(matches!(err, ConfigError::Terrain(_)), "{err:?}");
        assert!(err.to_string().contains("inflation_radius_m"), "{err}");
        // Not TOML: the TOML error, with its line, is the message.
        let err = BaseConfig::from_toml_str("[mission]\ntimeout_s = \"soon\"\n").unwrap_err();
        let ConfigError::Parse(toml) = &err else {
            panic!("{err:?}")
        };
        assert!(toml.span().is_some(), "{err}");
        assert!(err.to_string().contains("timeout_s"), "{err}");
    }

    #[test]
    fn a_station_is_not_made_from_an_invalid_configuration() {
        let mut config = BaseConfig::default();
        config.persist.dir = "".into();
        let err = crate::state::Station::new(config).err().expect("refused");
        assert_eq!(err.to_string(), "persist.dir must not be empty");
    }
}
