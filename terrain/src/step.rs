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
//! within `canopy_margin_m` of them: a patch's edge is known to a cell or two, and a canopy
//! pixel the segmenter missed would wall every patch off with a false 0.2 m step.
//!
//! Beside the step, [`STEP_UPPER`]: the same pairs' differences with both margins added, the
//! largest step the noise leaves possible. Far from the camera the margins exceed a low log's
//! height, so the step reads 0 there although a step may be; the traversability of such a cell
//! is sent with the undecided variance (`TraversabilityConfig::undecided_step_variance`), so
//! that the global map never lets far views dilute a near one that saw the step.

use serde::{Deserialize, Serialize};

use crate::elevation::ELEVATION_VARIANCE;
use crate::grid_map::{GridMap, GridMapError};

/// The layer of steps (metres; NaN where the cell's height is unknown or masked).
pub const STEP: &str = "step";
/// The largest step the heights' noise leaves possible: the same pairs' differences with both
/// margins added instead of taken off (metres; NaN where [`STEP`] is). Where it exceeds the
/// critical step and [`STEP`] does not, this view cannot tell whether a step is there.
pub const STEP_UPPER: &str = "step_upper";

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

    /// The neighbours within the radius (at least the eight adjacent cells), each as
    /// `(dx, dy, runs)`: `runs` of its own lengths make a flat run.
    fn offsets(&self, resolution_m: f64) -> Vec<(i64, i64, i64)> {
        let rr = (self.radius_m / resolution_m).max(1.5);
        let ri = rr.floor() as i64;
        let run_cells = self.flat_run_m / resolution_m;
        (-ri..=ri)
            .flat_map(|dy| (-ri..=ri).map(move |dx| (dx, dy)))
            .filter(|&(dx, dy)| {
                (dx, dy) != (0, 0) && ((dx * dx + dy * dy) as f64) <= rr * rr + 1e-9
            })
            .map(|(dx, dy)| {
                let len = ((dx * dx + dy * dy) as f64).sqrt();
                (dx, dy, (run_cells / len - 1e-9).ceil().max(0.0) as i64)
            })
            .collect()
    }

    /// Steps on plain row-major slices of `[width, height]` cells: `heights` (NaN unknown),
    /// `variances` (NaN: no margin), `canopy` (cells under canopy). Writes `[out, upper]`: the
    /// step (NaN where none is judged) and the largest step the noise leaves possible
    /// ([`STEP_UPPER`], NaN where the step is).
    ///
    /// Computed a direction at a time over whole rows of a padded copy of the grid (no bounds
    /// test per cell, loops the compiler vectorises): for each pair of opposite neighbours
    /// `d` and `-d`, first whether the ground is level from each cell along `d` and along
    /// `-d`, then each cell's jump to its neighbour at `d` (and `-d`) where the ground is level
    /// behind it and beyond the neighbour. Equal, cell for cell, to the definition (the test
    /// `the_padded_grid_agrees_with_the_definition`).
    pub fn compute(
        &self,
        heights: &[f32],
        variances: &[f32],
        canopy: &[bool],
        [width, height]: [usize; 2],
        resolution_m: f64,
        [out, upper]: [&mut [f32]; 2],
    ) {
        let n = width * height;
        assert!(
            heights.len() == n
                && variances.len() == n
                && canopy.len() == n
                && out.len() == n
                && upper.len() == n,
            "slices must hold width * height values"
        );
        let offsets = self.offsets(resolution_m);
        let ri = offsets.iter().map(|o| o.0.abs()).max().unwrap_or(0);
        let canopy_r = (self.canopy_margin_m / resolution_m).round() as i64;
        // A border of unknown cells wider than any cell a pair's level runs reach from a cell
        // or its neighbour (or the canopy margin): an unknown height fails every comparison
        // (NaN), which is what an unknown or masked cell must do.
        let pad = (ri
            + offsets
                .iter()
                .map(|&(dx, dy, runs)| dx.abs().max(dy.abs()) * runs)
                .max()
                .unwrap_or(0)
            + 2)
        .max(canopy_r) as usize;
        let ri = ri as usize;
        let pw = width + 2 * pad;
        let mut z = vec![f32::NAN; pw * (height + 2 * pad)];
        // Each height's half-interval: k sigma.
        let mut m = vec![0.0_f32; z.len()];
        let k = self.confidence_sigmas as f32;
        for y in 0..height {
            let (row, prow) = (y * width, (y + pad) * pw + pad);
            z[prow..prow + width].copy_from_slice(&heights[row..row + width]);
            for (mp, v) in m[prow..prow + width]
                .iter_mut()
                .zip(&variances[row..row + width])
            {
                if v.is_finite() {
                    *mp = k * v.max(0.0).sqrt();
                }
            }
        }
        // Cells under canopy and near it are out, as unknown ones are.
        let disc: Vec<isize> = (-canopy_r..=canopy_r)
            .flat_map(|dy| (-canopy_r..=canopy_r).map(move |dx| (dx, dy)))
            .filter(|&(dx, dy)| dx * dx + dy * dy <= canopy_r * canopy_r)
            .map(|(dx, dy)| dy as isize * pw as isize + dx as isize)
            .collect();
        for i in (0..n).filter(|&i| canopy[i]) {
            let p = ((i / width + pad) * pw + i % width + pad) as isize;
            for &d in &disc {
                z[(p + d) as usize] = f32::NAN;
            }
        }
        let tol = self.flat_tolerance_m as f32;
        // Level runs are wanted for the cells and their neighbours: rows pad - ri - 1 to
        // pad + height + ri + 1 of the padded grid (a row more, for the neighbours of a row's
        // ends), `lo..hi`; steps for the cells' rows.
        let (lo, hi) = ((pad - ri - 1) * pw, (pad + height + ri + 1) * pw);
        let len = hi - lo;
        let (z0, m0) = (&z[lo..hi], &m[lo..hi]);
        // `v` shifted by `d` cells, over `lo..hi`.
        let at = |v: &'_ [f32], d: isize| -> std::ops::Range<usize> {
            let s = (lo as isize + d) as usize;
            debug_assert!(s + len <= v.len());
            s..s + len
        };
        let level = |d: isize, runs: isize, out: &mut Vec<u32>| {
            out.clear();
            out.resize(len, 1);
            for s in 1..=runs {
                let r = at(&z, s * d);
                for (((o, (&a, &ma)), &b), &mb) in out
                    .iter_mut()
                    .zip(z0.iter().zip(m0))
                    .zip(&z[r.clone()])
                    .zip(&m[r])
                {
                    *o &= ((b - a).abs() <= tol + ma + mb) as u32;
                }
            }
        };
        let (cells, cells_len) = ((ri + 1) * pw, height * pw);
        let mut steps = vec![0.0_f32; cells_len];
        let mut uppers = vec![0.0_f32; cells_len];
        let (mut along, mut against) = (Vec::new(), Vec::new());
        for &(dx, dy, runs) in offsets.iter().filter(|o| o.1 > 0 || (o.1 == 0 && o.0 > 0)) {
            let d = dy as isize * pw as isize + dx as isize;
            level(d, runs as isize, &mut along);
            level(-d, runs as isize, &mut against);
            // The neighbour at e (d, then -d): level ground behind the cell (from it along
            // -e) and beyond the neighbour (from it along e).
            for (e, behind, beyond) in [(d, &against, &along), (-d, &along, &against)] {
                let r = at(&z, e);
                let nb = (cells as isize + e) as usize;
                for ((((((st, up), &a), &ma), (&b, &mb)), &lb), &ln) in steps
                    .iter_mut()
                    .zip(uppers.iter_mut())
                    .zip(&z0[cells..cells + cells_len])
                    .zip(&m0[cells..cells + cells_len])
                    .zip(
                        z[r.clone()][cells..cells + cells_len]
                            .iter()
                            .zip(&m[r][cells..cells + cells_len]),
                    )
                    .zip(&behind[cells..cells + cells_len])
                    .zip(&beyond[nb..nb + cells_len])
                {
                    // NaN (an unknown neighbour) is no step: it exceeds nothing. Without a
                    // branch, so that the loop vectorises.
                    let level = (lb & ln) != 0;
                    let diff = (a - b).abs();
                    let (jump, most) = (diff - ma - mb, diff + ma + mb);
                    *st = if level & (jump > *st) { jump } else { *st };
                    *up = if level & (most > *up) { most } else { *up };
                }
            }
        }
        for y in 0..height {
            let (row, srow) = (y * width, y * pw + pad);
            for ((((o, u), &s), &us), &zi) in out[row..row + width]
                .iter_mut()
                .zip(&mut upper[row..row + width])
                .zip(&steps[srow..srow + width])
                .zip(&uppers[srow..srow + width])
                .zip(&z0[cells + srow..cells + srow + width])
            {
                (*o, *u) = if zi.is_finite() {
                    (s, us)
                } else {
                    (f32::NAN, f32::NAN)
                };
            }
        }
    }

    /// Writes the [`STEP`] and [`STEP_UPPER`] layers of `map` from `heights` (row-major, the
    /// elevation with masked cells NaN) and `canopy` (row-major), with the map's
    /// `elevation_variance`.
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
        let (mut out, mut upper) = (vec![f32::NAN; w * h], vec![f32::NAN; w * h]);
        self.compute(
            heights,
            &variances,
            canopy,
            [w, h],
            map.resolution_m(),
            [&mut out, &mut upper],
        );
        let id = map.ensure_layer(STEP);
        map.write_row_major(id, &out)?;
        let id = map.ensure_layer(STEP_UPPER);
        map.write_row_major(id, &upper)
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
        let (mut out, mut upper) = (vec![0.0; n], vec![0.0; n]);
        StepConfig::default().compute(
            heights,
            &vec![variance; n],
            canopy,
            [W, n / W],
            0.05,
            [&mut out, &mut upper],
        );
        // The upper bound lies above the step by both margins at most, never below it.
        for (s, u) in out.iter().zip(&upper) {
            assert!(
                s.is_nan() == u.is_nan() && (s.is_nan() || u >= s),
                "{s} above its bound {u}"
            );
        }
        out
    }

    /// 24 x 3 cells of 0.05 m: level ground, then a 0.12 m block from x = 12.
    fn block() -> Vec<f32> {
        (0..W * ROWS)
            .map(|i| if i % W >= 12 { 0.12 } else { 0.0 })
            .collect()
    }

    /// The definition, written plainly (bounds tested at every index): the padded
    /// [`StepConfig::compute`] must agree with it everywhere.
    fn reference(
        cfg: &StepConfig,
        heights: &[f32],
        variances: &[f32],
        canopy: &[bool],
        [width, height]: [usize; 2],
        resolution_m: f64,
        [out, upper]: [&mut [f32]; 2],
    ) {
        let n = width * height;
        assert!(
            heights.len() == n && variances.len() == n && canopy.len() == n && out.len() == n,
            "slices must hold width * height values"
        );
        // Each height's half-interval: k sigma.
        let k = cfg.confidence_sigmas as f32;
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
        let r = (cfg.canopy_margin_m / resolution_m).round() as i64;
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
        let rr = (cfg.radius_m / resolution_m).max(1.5);
        let ri = rr.floor() as i64;
        let run_cells = cfg.flat_run_m / resolution_m;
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
        let tol = cfg.flat_tolerance_m as f32;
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
                    upper[i] = f32::NAN;
                    continue;
                }
                let (zi, mi) = (heights[i], margin[i]);
                let (mut step, mut most) = (0.0_f32, 0.0_f32);
                for &(dx, dy, runs) in &offsets {
                    let (nx, ny) = (x + dx, y + dy);
                    let Some(j) = at(nx, ny) else { continue };
                    if !judged[j] {
                        continue;
                    }
                    let jump = (zi - heights[j]).abs() - mi - margin[j];
                    // Level ground behind this cell and beyond the neighbour (level ground on
                    // one side only closed rough rock in five times as many places).
                    let level_both = level(x, y, -dx, -dy, runs) && level(nx, ny, dx, dy, runs);
                    if jump > step && level_both {
                        step = jump;
                    }
                    let bound = (zi - heights[j]).abs() + mi + margin[j];
                    if bound > most && level_both {
                        most = bound;
                    }
                }
                out[i] = step;
                upper[i] = most;
            }
        }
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

    #[test]
    fn the_padded_grid_agrees_with_the_definition() {
        // Random terraces, ramps, noise, unknown cells and canopy on a grid that is not
        // square, under two configurations (a wider radius and canopy margin than the pad
        // the run alone needs).
        let mut state = 7_u64;
        let mut next = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 40) as f32 / (1u64 << 24) as f32
        };
        let (w, h) = (37, 23);
        for config in [
            StepConfig::default(),
            StepConfig {
                radius_m: 0.16,
                canopy_margin_m: 0.4,
                flat_run_m: 0.05,
                ..StepConfig::default()
            },
        ] {
            for trial in 0..20 {
                let heights: Vec<f32> = (0..w * h)
                    .map(|i| {
                        let (x, y) = ((i % w) as f32, (i / w) as f32);
                        let terrace = ((x + 0.5 * y) / 6.0).floor() * 0.1 * (trial % 3) as f32;
                        let z = terrace + 0.01 * next() * (trial % 4) as f32;
                        if next() < 0.03 { f32::NAN } else { z }
                    })
                    .collect();
                let variances: Vec<f32> = (0..w * h)
                    .map(|_| {
                        if next() < 0.05 {
                            f32::NAN
                        } else {
                            1e-6 + 1e-4 * next()
                        }
                    })
                    .collect();
                let canopy: Vec<bool> = (0..w * h)
                    .map(|_| next() < 0.01 * (trial % 2) as f32)
                    .collect();
                let (mut fast, mut slow) = (vec![0.0; w * h], vec![0.0; w * h]);
                let (mut fast_up, mut slow_up) = (vec![0.0; w * h], vec![0.0; w * h]);
                config.compute(
                    &heights,
                    &variances,
                    &canopy,
                    [w, h],
                    0.05,
                    [&mut fast, &mut fast_up],
                );
                reference(
                    &config,
                    &heights,
                    &variances,
                    &canopy,
                    [w, h],
                    0.05,
                    [&mut slow, &mut slow_up],
                );
                let same = |a: f32, b: f32| a == b || (a.is_nan() && b.is_nan());
                for i in 0..w * h {
                    assert!(
                        same(fast_up[i], slow_up[i]),
                        "trial {trial}, cell {i}: bound {} against {}",
                        fast_up[i],
                        slow_up[i]
                    );
                    assert!(
                        fast[i] == slow[i] || (fast[i].is_nan() && slow[i].is_nan()),
                        "trial {trial}, cell {i}: {} against {}",
                        fast[i],
                        slow[i]
                    );
                }
                assert!(
                    slow.iter().any(|&s| s > 0.05) || trial % 3 == 0,
                    "trial {trial} has steps"
                );
            }
        }
    }
}
