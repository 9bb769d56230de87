//! Semantic evidence per cell, fused over frames (method.md 1).
//!
//! A segmenter labels pixels (`plants`, `water`, other); the agent projects each labelled pixel to
//! the ground and hands the labelled points of one frame to [`SemanticFusion::integrate`]. Each
//! cell keeps, per class, the probability that it belongs to the class, updated in log-odds once
//! per frame by the fraction of that frame's points in the cell that carried the label. One frame
//! is one vote however many pixels fall in the cell, so a cell near the camera does not outvote
//! the rest of the map, and one odd frame does not flip a cell that many frames agree on.

use serde::{Deserialize, Serialize};

use crate::grid_map::{GridMap, LayerId};

/// Probability layers per class; the names are the wire names of `protocol::map::layer_names`.
pub const PLANTS: &str = "semantic_plants";
pub const WATER: &str = "semantic_water";

/// What a segmenter says of one pixel.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Label {
    Other,
    Plants,
    Water,
}

/// The questionable classes: terrain that vision cannot judge and a probe must.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SemanticClass {
    Plants,
    Water,
}

impl SemanticClass {
    pub const ALL: [SemanticClass; 2] = [SemanticClass::Plants, SemanticClass::Water];

    pub fn layer(self) -> &'static str {
        match self {
            SemanticClass::Plants => PLANTS,
            SemanticClass::Water => WATER,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            SemanticClass::Plants => "plants",
            SemanticClass::Water => "water",
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SemanticConfig {
    /// Log-odds added in a frame where every point of the cell carries the class.
    pub hit_log_odds: f32,
    /// Log-odds removed in a frame where no point of the cell carries the class.
    pub miss_log_odds: f32,
    /// Log-odds are clamped to +-this, so that evidence can always be overturned.
    pub max_log_odds: f32,
    /// A class is "known" in a cell once its probability reaches this.
    pub known_probability: f32,
    /// Points in a cell below this count in a frame are ignored (a stray pixel is no vote).
    pub min_points_per_cell: u32,
}

impl Default for SemanticConfig {
    fn default() -> Self {
        Self {
            hit_log_odds: 0.6,
            miss_log_odds: 0.4,
            max_log_odds: 4.0,
            known_probability: 0.7,
            min_points_per_cell: 1,
        }
    }
}

/// Fuses labelled points into the `plants` and `water` probability layers.
#[derive(Clone, Debug, Default)]
pub struct SemanticFusion {
    config: SemanticConfig,
    /// Per-frame counts per cell (storage order): total, plants, water.
    counts: Vec<[u32; 3]>,
    touched: Vec<usize>,
}

impl SemanticFusion {
    pub fn new(config: SemanticConfig) -> Self {
        Self {
            config,
            ..Self::default()
        }
    }

    pub fn config(&self) -> &SemanticConfig {
        &self.config
    }

    pub fn layers(map: &mut GridMap) -> (LayerId, LayerId) {
        (map.ensure_layer(PLANTS), map.ensure_layer(WATER))
    }

    /// Fuses one frame's labelled ground points (world frame, metres). Returns the number of
    /// cells that received a vote.
    pub fn integrate(&mut self, map: &mut GridMap, points: &[([f32; 2], Label)]) -> usize {
        let (plants, water) = Self::layers(map);
        let g = *map.geometry();
        self.counts.clear();
        self.counts.resize(g.len(), [0; 3]);
        self.touched.clear();
        let (rows, cols) = map.storage_tables();
        let origin = g.origin();
        let inv_res = 1.0 / g.resolution_m as f32;
        for &([x, y], label) in points {
            let fx = (x - origin.x as f32) * inv_res;
            let fy = (y - origin.y as f32) * inv_res;
            if !(fx >= 0.0 && fy >= 0.0) {
                continue;
            }
            let (ix, iy) = (fx as usize, fy as usize);
            if ix >= g.width || iy >= g.height {
                continue;
            }
            let offset = rows[iy] + cols[ix];
            let c = &mut self.counts[offset];
            if c[0] == 0 {
                self.touched.push(offset);
            }
            c[0] += 1;
            match label {
                Label::Plants => c[1] += 1,
                Label::Water => c[2] += 1,
                Label::Other => {}
            }
        }
        let cfg = &self.config;
        let (p_layer, w_layer) = map.storage_two_mut(plants, water);
        let mut voted = 0;
        for &offset in &self.touched {
            let [total, n_plants, n_water] = self.counts[offset];
            if total < cfg.min_points_per_cell {
                continue;
            }
            voted += 1;
            for (layer, n) in [(&mut *p_layer, n_plants), (&mut *w_layer, n_water)] {
                let fraction = n as f32 / total as f32;
                let delta = fraction * cfg.hit_log_odds - (1.0 - fraction) * cfg.miss_log_odds;
                let prior = layer[offset];
                let l = if prior.is_nan() { 0.0 } else { logit(prior) };
                layer[offset] = sigmoid((l + delta).clamp(-cfg.max_log_odds, cfg.max_log_odds));
            }
        }
        voted
    }
}

fn logit(p: f32) -> f32 {
    let p = p.clamp(1e-6, 1.0 - 1e-6);
    (p / (1.0 - p)).ln()
}

fn sigmoid(l: f32) -> f32 {
    1.0 / (1.0 + (-l).exp())
}

/// The class a cell is known to be, if any: the likelier of the classes whose probability
/// reaches `known_probability`.
pub fn known_class(p_plants: f32, p_water: f32, known_probability: f32) -> Option<SemanticClass> {
    let plants = p_plants >= known_probability;
    let water = p_water >= known_probability;
    match (plants, water) {
        (true, true) if p_water > p_plants => Some(SemanticClass::Water),
        (true, _) => Some(SemanticClass::Plants),
        (false, true) => Some(SemanticClass::Water),
        (false, false) => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid_map::{Geometry, Position};

    fn map() -> GridMap {
        GridMap::new(
            Geometry::new(0.1, 10, 10, Position::new(0.0, 0.0)).unwrap(),
            &[],
        )
        .unwrap()
    }

    fn frame(label: Label, n: usize) -> Vec<([f32; 2], Label)> {
        (0..n).map(|_| ([0.55, 0.55], label)).collect()
    }

    #[test]
    fn evidence_accumulates_over_frames_not_pixels() {
        let mut fusion = SemanticFusion::new(SemanticConfig::default());
        let mut m = map();
        // One frame with a thousand plant pixels is one vote: not yet known (two agreeing frames
        // make a class known).
        fusion.integrate(&mut m, &frame(Label::Plants, 1000));
        let p1 = m.at_position(PLANTS, Position::new(0.55, 0.55)).unwrap();
        assert!((p1 - sigmoid(0.6)).abs() < 1e-6);
        assert!(known_class(p1, 0.0, 0.7).is_none());
        fusion.integrate(&mut m, &frame(Label::Plants, 3));
        let p2 = m.at_position(PLANTS, Position::new(0.55, 0.55)).unwrap();
        assert!((p2 - sigmoid(1.2)).abs() < 1e-6);
        assert_eq!(known_class(p2, 0.0, 0.7), Some(SemanticClass::Plants));
        // Water evidence went down at the same time.
        let w = m.at_position(WATER, Position::new(0.55, 0.55)).unwrap();
        assert!((w - sigmoid(-0.8)).abs() < 1e-6);
        // Unobserved cells stay unknown.
        assert!(
            m.at_position(PLANTS, Position::new(0.05, 0.05))
                .unwrap()
                .is_nan()
        );
    }

    #[test]
    fn evidence_saturates_and_can_be_overturned() {
        let mut fusion = SemanticFusion::new(SemanticConfig::default());
        let mut m = map();
        for _ in 0..50 {
            fusion.integrate(&mut m, &frame(Label::Water, 5));
        }
        let w = m.at_position(WATER, Position::new(0.55, 0.55)).unwrap();
        assert!((w - sigmoid(4.0)).abs() < 1e-5);
        let mut frames = 0;
        while known_class(
            0.0,
            m.at_position(WATER, Position::new(0.55, 0.55)).unwrap(),
            0.7,
        )
        .is_some()
        {
            fusion.integrate(&mut m, &frame(Label::Other, 5));
            frames += 1;
            assert!(frames < 20);
        }
        // From +4 down past logit(0.7) = 0.85 at 0.4 a frame: 8 frames.
        assert_eq!(frames, 8);
    }

    #[test]
    fn mixed_cells_vote_by_fraction() {
        let mut fusion = SemanticFusion::new(SemanticConfig::default());
        let mut m = map();
        let mut pts = frame(Label::Plants, 3);
        pts.extend(frame(Label::Other, 1));
        fusion.integrate(&mut m, &pts);
        let p = m.at_position(PLANTS, Position::new(0.55, 0.55)).unwrap();
        assert!((p - sigmoid(0.75 * 0.6 - 0.25 * 0.4)).abs() < 1e-6);
    }

    #[test]
    fn known_class_prefers_the_likelier() {
        assert_eq!(known_class(0.9, 0.8, 0.7), Some(SemanticClass::Plants));
        assert_eq!(known_class(0.75, 0.8, 0.7), Some(SemanticClass::Water));
        assert_eq!(known_class(0.2, 0.71, 0.7), Some(SemanticClass::Water));
        assert_eq!(known_class(f32::NAN, f32::NAN, 0.7), None);
    }
}
