//! The per-frame perception pipeline (method.md 1 and 3): an RGB-D frame and the pose it was taken
//! from become the robot-centric local map's layers.
//!
//! deprojection → world points → elevation (Kalman) → slope, roughness; colour → [`Segmenter`] →
//! labelled ground points → semantic evidence; then Algorithm 1 with whatever collapsibility the
//! probing planner has written.
//!
//! Invariant: this module sees only sensor frames ([`RgbdFrame`]), the camera mount and the
//! robot's own pose estimate; it never reads the simulated world.
//!
//! Two decisions the paper leaves open:
//! - Points labelled `plants` do not enter the elevation map: depth hits the canopy, which is not
//!   what bears a foot. Their cells are judged by semantics and the probe (Algorithm 1 puts both
//!   above geometry), and the soil around a patch keeps a flat geometry instead of a false 0.2 m
//!   step that would wall every patch off. For the same reason cells whose plants evidence
//!   reaches `canopy_mask_probability` take no part in the slope and roughness fit (canopy pixels
//!   the segmenter misses would otherwise bring the canopy's height back in).
//! - Water pixels without a depth return (about 30 % on water) are projected along their ray onto
//!   the local ground plane, so that the water is seen where depth fails.

use hardware::{CameraMount, RgbdFrame, RigidTransform};
use serde::{Deserialize, Serialize};
use terrain::config::TerrainConfig;
use terrain::elevation::{ElevationMapper, IntegrationStats};
use terrain::grid_map::{Geometry, GridMap, Position};
use terrain::semantics::{Label, SemanticFusion};
use terrain::slope::SlopeEstimator;

use crate::segmenter::Segmenter;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PerceptionConfig {
    /// Side of the square robot-centric local map.
    pub map_size_m: f64,
    pub resolution_m: f64,
    /// The map's centre sits this far ahead of the robot: the camera sees nothing behind it.
    pub map_center_ahead_m: f64,
    /// Use every n-th pixel in each direction (1: all).
    pub pixel_stride: usize,
    /// Cells whose plants evidence reaches this take no part in the slope and roughness fit:
    /// their heights are the canopy's (canopy pixels the segmenter missed), not the support's,
    /// and would make the soil around every patch look like the foot of a wall.
    pub canopy_mask_probability: f32,
}

impl Default for PerceptionConfig {
    fn default() -> Self {
        Self {
            map_size_m: 8.0,
            resolution_m: 0.05,
            map_center_ahead_m: 1.5,
            pixel_stride: 1,
            canopy_mask_probability: 0.5,
        }
    }
}

/// What one frame did, for logs, tests and benchmarks.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameStats {
    pub seq: u64,
    pub pixels_with_depth: usize,
    pub plants_pixels: usize,
    pub water_pixels: usize,
    /// Water pixels without depth placed on the ground plane.
    pub water_projected: usize,
    pub elevation: IntegrationStats,
    pub semantic_cells_voted: usize,
}

pub struct Perception {
    config: PerceptionConfig,
    terrain: TerrainConfig,
    map: GridMap,
    elevation: ElevationMapper,
    semantics: SemanticFusion,
    slope: SlopeEstimator,
    segmenter: Box<dyn Segmenter>,
    labels: Vec<Label>,
    points: Vec<[f32; 3]>,
    labelled: Vec<([f32; 2], Label)>,
    heights: Vec<f32>,
    scratch: Vec<f32>,
    /// Row-major: cells under canopy (masked from the slope fit and the step).
    canopy: Vec<bool>,
    last_stamp_s: Option<f64>,
}

impl Perception {
    pub fn new(
        config: PerceptionConfig,
        terrain: TerrainConfig,
        segmenter: Box<dyn Segmenter>,
        start: Position,
    ) -> Result<Self, terrain::grid_map::GridMapError> {
        let geometry = Geometry::centered(
            config.resolution_m,
            config.map_size_m,
            config.map_size_m,
            start,
        )?;
        let mut map = GridMap::new(geometry, &[])?;
        // The layers exist from the start, so that every consumer finds them.
        ElevationMapper::layers(&mut map);
        SemanticFusion::layers(&mut map);
        Ok(Self {
            map,
            elevation: ElevationMapper::new(terrain.elevation.clone()),
            semantics: SemanticFusion::new(terrain.semantics.clone()),
            slope: SlopeEstimator::new(terrain.slope.clone()),
            config,
            terrain,
            segmenter,
            labels: Vec::new(),
            points: Vec::new(),
            labelled: Vec::new(),
            heights: Vec::new(),
            scratch: Vec::new(),
            canopy: Vec::new(),
            last_stamp_s: None,
        })
    }

    pub fn map(&self) -> &GridMap {
        &self.map
    }

    /// The local map, for the probing planner to write collapsibility into.
    pub fn map_mut(&mut self) -> &mut GridMap {
        &mut self.map
    }

    pub fn terrain(&self) -> &TerrainConfig {
        &self.terrain
    }

    /// Marks the ground under and around a robot standing at `(x, y)` as known flat ground at
    /// `ground_z_m`: it stands there, and its camera cannot see its own feet. Real measurements
    /// fuse over this prior as soon as they come.
    pub fn seed_ground(&mut self, x_m: f64, y_m: f64, radius_m: f64, ground_z_m: f64) {
        let (h, v) = ElevationMapper::layers(&mut self.map);
        let cells: Vec<_> = self
            .map
            .geometry()
            .circle_indices(Position::new(x_m, y_m), radius_m)
            .collect();
        for index in cells {
            self.map.set(h, index, ground_z_m as f32);
            // About the sensor's variance at 1 m: a prior, not a certainty.
            self.map.set(v, index, 1e-4);
        }
    }

    /// Moves the robot-centric map to follow the robot at `(x, y)` facing `heading_rad`.
    pub fn follow(&mut self, x_m: f64, y_m: f64, heading_rad: f64) {
        let ahead = self.config.map_center_ahead_m;
        self.map.move_to(Position::new(
            x_m + ahead * heading_rad.cos(),
            y_m + ahead * heading_rad.sin(),
        ));
    }

    /// Fuses one frame. `world_from_body` is the robot's pose estimate at the frame's stamp,
    /// `ground_z_m` the height of the ground the robot stands on (for rays without depth).
    pub fn process(
        &mut self,
        frame: &RgbdFrame,
        world_from_body: &RigidTransform,
        mount: &CameraMount,
        ground_z_m: f64,
    ) -> FrameStats {
        let mut stats = FrameStats {
            seq: frame.seq,
            ..FrameStats::default()
        };
        let yaw = world_from_body.rotation[1][0].atan2(world_from_body.rotation[0][0]);
        let t = world_from_body.translation_m;
        self.follow(t[0], t[1], yaw);
        if let Some(last) = self.last_stamp_s {
            self.elevation.predict(&mut self.map, frame.stamp_s - last);
        }
        self.last_stamp_s = Some(frame.stamp_s);

        self.segmenter.segment(frame, &mut self.labels);
        let world_from_camera = world_from_body.compose(&mount.body_from_camera);
        let origin = world_from_camera.translation_m;
        let r = world_from_camera.rotation;
        let k = frame.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        let stride = self.config.pixel_stride.max(1);
        let max_ray_m = k.max_depth_m;
        self.points.clear();
        self.labelled.clear();
        if frame.depth_m.len() != w * h || frame.rgb.len() != w * h || self.labels.len() != w * h {
            // A malformed frame is dropped whole; half a frame would bias the map.
            return stats;
        }
        let (inv_fx, inv_fy) = (1.0 / k.fx, 1.0 / k.fy);
        for v in (0..h).step_by(stride) {
            let ry = (v as f64 - k.cy) * inv_fy;
            for u in (0..w).step_by(stride) {
                let i = v * w + u;
                let label = self.labels[i];
                let rx = (u as f64 - k.cx) * inv_fx;
                // The ray through the pixel at unit depth, in the world frame.
                let d = [
                    r[0][0] * rx + r[0][1] * ry + r[0][2],
                    r[1][0] * rx + r[1][1] * ry + r[1][2],
                    r[2][0] * rx + r[2][1] * ry + r[2][2],
                ];
                let depth = frame.depth_m[i];
                match label {
                    Label::Plants => stats.plants_pixels += 1,
                    Label::Water => stats.water_pixels += 1,
                    Label::Other => {}
                }
                if depth.is_finite() {
                    stats.pixels_with_depth += 1;
                    let z = depth as f64;
                    let p = [
                        origin[0] + d[0] * z,
                        origin[1] + d[1] * z,
                        origin[2] + d[2] * z,
                    ];
                    if label != Label::Plants {
                        self.points.push([p[0] as f32, p[1] as f32, p[2] as f32]);
                    }
                    self.labelled.push(([p[0] as f32, p[1] as f32], label));
                } else if label == Label::Water && d[2] < -1e-6 {
                    // Where the ray meets the ground plane, if the camera could have seen it.
                    let s = (ground_z_m - origin[2]) / d[2];
                    let range = s * (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                    if s > 0.0 && range <= max_ray_m {
                        let p = [origin[0] + d[0] * s, origin[1] + d[1] * s];
                        self.labelled.push(([p[0] as f32, p[1] as f32], label));
                        stats.water_projected += 1;
                    }
                }
            }
        }
        stats.elevation = self
            .elevation
            .integrate(&mut self.map, origin, &self.points);
        stats.semantic_cells_voted = self.semantics.integrate(&mut self.map, &self.labelled);
        stats
    }

    /// Recomputes slope, roughness and traversability (call after the probing planner has
    /// written its collapsibility for this frame).
    pub fn update_traversability(&mut self) -> Result<(), terrain::grid_map::GridMapError> {
        use terrain::elevation::ELEVATION;
        use terrain::semantics::PLANTS;
        use terrain::slope::{ROUGHNESS, SLOPE};
        let (w, h) = (self.map.width(), self.map.height());
        let elevation = self.map.require_layer(ELEVATION)?;
        let mut heights = std::mem::take(&mut self.heights);
        heights.resize(w * h, f32::NAN);
        self.map.copy_row_major(elevation, &mut heights);
        let mut canopy = std::mem::take(&mut self.canopy);
        canopy.clear();
        canopy.resize(w * h, false);
        if let Some(plants) = self.map.layer_id(PLANTS) {
            let threshold = self.config.canopy_mask_probability;
            let mut evidence = std::mem::take(&mut self.scratch);
            evidence.resize(w * h, f32::NAN);
            self.map.copy_row_major(plants, &mut evidence);
            mask_canopy(&mut heights, &evidence, threshold, &mut canopy);
            self.scratch = evidence;
        }
        self.terrain
            .step
            .update_map(&mut self.map, &heights, &canopy)?;
        self.canopy = canopy;
        let mut slope = vec![f32::NAN; w * h];
        let mut roughness = vec![f32::NAN; w * h];
        self.slope.compute(
            &heights,
            w,
            h,
            self.map.resolution_m(),
            &mut slope,
            &mut roughness,
        );
        self.heights = heights;
        let slope_id = self.map.ensure_layer(SLOPE);
        let rough_id = self.map.ensure_layer(ROUGHNESS);
        self.map.write_row_major(slope_id, &slope)?;
        self.map.write_row_major(rough_id, &roughness)?;
        self.terrain
            .traversability
            .update_map(&mut self.map, self.terrain.semantics.known_probability)
    }
}

/// Masks the cells under canopy: where the plants evidence reaches `threshold`, the height is
/// the canopy's, not the support's, so it becomes unknown (NaN) and the cell is marked in
/// `canopy`. The live pipeline and `analyze` share it (row-major slices of one size).
pub fn mask_canopy(heights: &mut [f32], plants: &[f32], threshold: f32, canopy: &mut [bool]) {
    for ((z, p), c) in heights.iter_mut().zip(plants).zip(canopy.iter_mut()) {
        if *p >= threshold {
            *z = f32::NAN;
            *c = true;
        }
    }
}
