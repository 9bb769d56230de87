//! Height steps: the edges of blocks too low for the slope window to judge (our addition to
//! Algorithm 1; method.md 3 is silent).
//!
//! The slope of a plane fitted over a 0.3 m window smears a vertical edge over the window: a
//! block 0.12 m high reads a slope of about 20 degrees at its edge, ground a foot may take,
//! and the simulator (like a real foot on a log) counts any touch of an obstacle as a
//! collision. A step is judged on the elevation itself instead: a cell's step is the largest
//! height difference to a neighbour within `radius_m` (0.1 m: two cells across, since the map
//! blurs a vertical face over one cell) that both estimates' noise cannot explain,
//!
//! ```text
//! step(i) = max over neighbours j of  |z_i - z_j| - k (sigma_i + sigma_j),   at least 0
//! ```
//!
//! counted only where the ground on both sides of the pair is level for `flat_run_m` in line
//! with it (the foot of a block and its top): rough rock rises as steeply over 0.1 m in
//! places, but seldom between level stretches. Algorithm 1's geometry branch makes a cell whose
//! step exceeds `critical_step_m` untraversable, on both sides of the edge. A ramp of 30
//! degrees rises 0.058 m over 0.1 m, so the rule closes no ramp the slope left open. Cells
//! under canopy take no part (their heights are the canopy's, not the soil's), nor do cells
//! within `canopy_margin_m` of them: a patch's edge is known to a cell or two, and a canopy pixel the segmenter missed would wall every patch off with a false 0.2 m step.

use serde::{Deserialize, Serialize};

use crate::elevation::ELEVATION_VARIANCE;
use crate::grid_map::{GridMap, GridMapError};

/// The layer of steps (metres; NaN where the cell's height is unknown or masked).
pub const STEP: &str = "step";

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StepConfig {
    /// Neighbours within this distance are compared (0.1 m: two cells across, so that an edge
    /// the map blurred over one cell, heights 0, 0.06, 0.12, still reads 0.12).
    pub radius_m: f64,
    /// `k`: a difference counts only beyond this many standard deviations of each height.
    pub confidence_sigmas: f64,
    /// A step is an edge between level grounds: the heights on each side of it stay within
    /// `flat_tolerance_m` (plus their noise) of the edge's for this far, in line with the
    /// step (the ground at a block's foot, and its top). Rough rock rises as steeply over
    /// 0.1 m in places, but seldom between level stretches.
    pub flat_run_m: f64,
    pub flat_tolerance_m: f64,
    /// Cells within this of a masked canopy cell take no part.
    pub canopy_margin_m: f64,
}

impl Default for StepConfig {
    fn default() -> Self {
        Self {
            radius_m: 0.1,
            confidence_sigmas: 2.0,
            flat_run_m: 0.15,
            flat_tolerance_m: 0.01,
            canopy_margin_m: 0.1,
        }
    }
}

impl StepConfig {
    pub fn validate(&self) -> Result<(), String> {
        let within = |name: &str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && v >= lo && v <= hi {
                Ok(())
            } else {
                Err(format!("{name} must lie in [{lo}, {hi}], got {v}"))
            }
        };
        within("radius_m", self.radius_m, 0.0, 1.0)?;
        if self.radius_m <= 0.0 {
            return Err(format!("radius_m must be positive, got {}", self.radius_m));
        }
        within("confidence_sigmas", self.confidence_sigmas, 0.0, 10.0)?;
        within("flat_run_m", self.flat_run_m, 0.0, 2.0)?;
        within("flat_tolerance_m", self.flat_tolerance_m, 0.0, 1.0)?;
        within("canopy_margin_m", self.canopy_margin_m, 0.0, 1.0)
    }

    /// Steps on plain row-major slices of `[width, height]` cells: `heights` (NaN unknown),
    /// `variances` (NaN: no margin), `canopy` (cells under canopy). Writes `out` (NaN where no
    /// step is judged).
    pub fn compute(
        &self,
        heights: &[f32],
        variances: &[f32],
        canopy: &[bool],
        [width, height]: [usize; 2],
        resolution_m: f64,
        out: &mut [f32],
    ) {
        let n = width * height;
        assert!(
            heights.len() == n && variances.len() == n && canopy.len() == n && out.len() == n,
            "slices must hold width * height values"
        );
        // Each height's half-interval: k sigma.
        let k = self.confidence_sigmas as f32;
        let margin: Vec<f32> = variances
            .iter()
            .map(|v| {
                if v.is_finite() {
                    k * v.max(0.0).sqrt()
                } else {
                    0.0
                }
            })
            .collect();
        // Cells near canopy are out, as are unknown ones.
        let mut judged: Vec<bool> = heights.iter().map(|z| z.is_finite()).collect();
        let r = (self.canopy_margin_m / resolution_m).round() as i64;
        let (w, h) = (width as i64, height as i64);
        for i in (0..n).filter(|&i| canopy[i]) {
            let (x, y) = ((i % width) as i64, (i / width) as i64);
            for dy in -r..=r {
                for dx in -r..=r {
                    let (nx, ny) = (x + dx, y + dy);
                    if dx * dx + dy * dy <= r * r && nx >= 0 && ny >= 0 && nx < w && ny < h {
                        judged[(ny * w + nx) as usize] = false;
                    }
                }
            }
        }
        // The neighbours within the radius (at least the eight adjacent cells), each with the
        // number of its own lengths a flat run takes.
        let rr = (self.radius_m / resolution_m).max(1.5);
        let ri = rr.floor() as i64;
        let run_cells = self.flat_run_m / resolution_m;
        let offsets: Vec<(i64, i64, i64)> = (-ri..=ri)
            .flat_map(|dy| (-ri..=ri).map(move |dx| (dx, dy)))
            .filter(|&(dx, dy)| {
                (dx, dy) != (0, 0) && ((dx * dx + dy * dy) as f64) <= rr * rr + 1e-9
            })
            .map(|(dx, dy)| {
                let len = ((dx * dx + dy * dy) as f64).sqrt();
                (dx, dy, (run_cells / len - 1e-9).ceil().max(0.0) as i64)
            })
            .collect();
        let tol = self.flat_tolerance_m as f32;
        let at = |x: i64, y: i64| -> Option<usize> {
            (x >= 0 && y >= 0 && x < w && y < h).then(|| (y * w + x) as usize)
        };
        // Level ground from cell (x, y) on, `runs` steps of (dx, dy): every cell known, judged,
        // within the tolerance of (x, y)'s height.
        let level = |x: i64, y: i64, dx: i64, dy: i64, runs: i64| -> bool {
            let Some(i) = at(x, y) else { return false };
            (1..=runs).all(|s| match at(x + s * dx, y + s * dy) {
                Some(j) if judged[j] => {
                    (heights[j] - heights[i]).abs() <= tol + margin[i] + margin[j]
                }
                _ => false,
            })
        };
        for y in 0..h {
            for x in 0..w {
                let i = (y * w + x) as usize;
                if !judged[i] {
                    out[i] = f32::NAN;
                    continue;
                }
                let (zi, mi) = (heights[i], margin[i]);
                let mut step = 0.0_f32;
                for &(dx, dy, runs) in &offsets {
                    let (nx, ny) = (x + dx, y + dy);
                    let Some(j) = at(nx, ny) else { continue };
                    if !judged[j] {
                        continue;
                    }
                    let jump = (zi - heights[j]).abs() - mi - margin[j];
                    // Level ground behind this cell and beyond the neighbour (level ground on
                    // one side only closed rough rock in five times as many places).
                    if jump > step && level(x, y, -dx, -dy, runs) && level(nx, ny, dx, dy, runs) {
                        step = jump;
                    }
                }
                out[i] = step;
            }
        }
    }

    /// Writes the [`STEP`] layer of `map` from `heights` (row-major, the elevation with masked
    /// cells NaN) and `canopy` (row-major), with the map's `elevation_variance`.
    pub fn update_map(
        &self,
        map: &mut GridMap,
        heights: &[f32],
        canopy: &[bool],
    ) -> Result<(), GridMapError> {
        let (w, h) = (map.width(), map.height());
        let variances = match map.layer_id(ELEVATION_VARIANCE) {
            Some(id) => map.to_row_major(id),
            None => vec![f32::NAN; w * h],
        };
        let mut out = vec![f32::NAN; w * h];
        self.compute(
            heights,
            &variances,
            canopy,
            [w, h],
            map.resolution_m(),
            &mut out,
        );
        let id = map.ensure_layer(STEP);
        map.write_row_major(id, &out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::traversability::TraversabilityConfig;

    const W: usize = 24;
    const ROWS: usize = 3;

    fn steps(heights: &[f32], variance: f32, canopy: &[bool]) -> Vec<f32> {
        let n = heights.len();
        let mut out = vec![0.0; n];
        StepConfig::default().compute(
            heights,
            &vec![variance; n],
            canopy,
            [W, n / W],
            0.05,
            &mut out,
        );
        out
    }

    /// 24 x 3 cells of 0.05 m: level ground, then a 0.12 m block from x = 12.
    fn block() -> Vec<f32> {
        (0..W * ROWS)
            .map(|i| if i % W >= 12 { 0.12 } else { 0.0 })
            .collect()
    }

    #[test]
    fn a_block_edge_is_a_step_on_both_sides_and_a_ramp_or_rough_ground_is_none() {
        let s = steps(&block(), 1e-6, &[false; W * ROWS]);
        for y in 0..ROWS {
            let row = &s[y * W..(y + 1) * W];
            // Two cells (0.1 m) on either side of the edge.
            assert!(row[10..14].iter().all(|&v| v > 0.11), "{row:?}");
            assert_eq!(row[9], 0.0);
            assert_eq!(row[14], 0.0);
        }
        // The same edge blurred over one cell (the face: heights 0, 0.06, 0.12) still reads
        // its whole height on both sides of the face.
        let blurred: Vec<f32> = block()
            .iter()
            .enumerate()
            .map(|(i, &z)| if i % W == 12 { 0.06 } else { z })
            .collect();
        let s = steps(&blurred, 1e-6, &[false; W * ROWS]);
        assert!(s[11] > 0.11 && s[13] > 0.11, "{s:?}");
        let c3 = TraversabilityConfig::default().critical_step_m as f32;
        // A 30 degree ramp: 0.058 m over two cells, and no level side.
        let ramp: Vec<f32> = (0..W * ROWS)
            .map(|i| (i % W) as f32 * 0.05 * 30f32.to_radians().tan())
            .collect();
        let s = steps(&ramp, 1e-6, &[false; W * ROWS]);
        assert!(s.iter().all(|&v| v < 0.06), "{s:?}");
        // Bumps 0.3 m apart, 0.12 m from trough to crest: as steep as the block over 0.1 m in
        // places, level nowhere.
        let bumps: Vec<f32> = (0..W * ROWS)
            .map(|i| 0.06 * ((i % W) as f32 * 0.05 / 0.3 * std::f32::consts::TAU).sin())
            .collect();
        let s = steps(&bumps, 1e-6, &[false; W * ROWS]);
        assert!(s.iter().all(|&v| v < c3), "{s:?}");
        // The block on the same bumps' level stretch: a step again.
        let mut mixed = block();
        for (i, z) in mixed.iter_mut().enumerate() {
            if i % W < 4 {
                *z = bumps[i];
            }
        }
        let s = steps(&mixed, 1e-6, &[false; W * ROWS]);
        assert!(s[11] > c3, "{s:?}");
    }

    #[test]
    fn noise_explains_a_difference_within_its_margin_and_canopy_takes_no_part() {
        // sigma = 0.03: 2 * 2 * 0.03 = 0.12 explained.
        let s = steps(&block(), 0.03 * 0.03, &[false; W * ROWS]);
        assert!(s.iter().all(|&v| v.abs() < 1e-6), "{s:?}");
        // Canopy at x = 20: it and cells within 0.1 m (two cells) are not judged; the edge
        // farther away still is (level ground on both its sides).
        let canopy: Vec<bool> = (0..W * ROWS).map(|i| i % W == 20).collect();
        let s = steps(&block(), 1e-6, &canopy);
        for y in 0..ROWS {
            let row = &s[y * W..(y + 1) * W];
            assert!(row[18..23].iter().all(|v| v.is_nan()), "{row:?}");
            assert!(row[10..14].iter().all(|&v| v > 0.11), "{row:?}");
        }
        // A top narrower than the level run (here: canopy two cells past the edge) is not
        // judged a step: the slope and roughness speak for it.
        let canopy: Vec<bool> = (0..W * ROWS).map(|i| i % W == 15).collect();
        let s = steps(&block(), 1e-6, &canopy);
        assert!(s[..13].iter().all(|&v| v < 0.01), "{s:?}");
        // Unknown heights are not judged and count as no neighbour.
        let mut holes = block();
        holes[12] = f32::NAN;
        let s = steps(&holes, 1e-6, &[false; W * ROWS]);
        assert!(s[12].is_nan());
        assert!(s[11] > 0.11, "the other neighbours still see the block");
    }
}
