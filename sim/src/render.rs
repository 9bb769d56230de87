//! Pictures of a scenario for people: a top view coloured by surface, and camera frames.

use std::io::BufWriter;
use std::path::Path;

use hardware::RgbdFrame;
use thiserror::Error;

use crate::scenario::{Scenario, Surface};
use crate::world::World;

#[derive(Debug, Error)]
pub enum RenderError {
    #[error("cannot write {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("cannot encode {path}: {source}")]
    Png {
        path: String,
        source: png::EncodingError,
    },
}

/// An RGB image.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<[u8; 3]>,
}

impl Image {
    pub fn new(width: usize, height: usize, fill: [u8; 3]) -> Self {
        Image {
            width,
            height,
            rgb: vec![fill; width * height],
        }
    }

    pub fn set(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            self.rgb[y as usize * self.width + x as usize] = c;
        }
    }

    pub fn write_png(&self, path: &Path) -> Result<(), RenderError> {
        let name = path.display().to_string();
        let file = std::fs::File::create(path).map_err(|source| RenderError::Io {
            path: name.clone(),
            source,
        })?;
        let mut enc =
            png::Encoder::new(BufWriter::new(file), self.width as u32, self.height as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc.write_header().map_err(|source| RenderError::Png {
            path: name.clone(),
            source,
        })?;
        let bytes: Vec<u8> = self.rgb.iter().flatten().copied().collect();
        writer
            .write_image_data(&bytes)
            .map_err(|source| RenderError::Png { path: name, source })
    }
}

/// The world from above: surface colours shaded by height, obstacles outlined, the start (green
/// disk with a heading tick) and the goal (red ring of the goal tolerance).
pub fn top_view(scenario: &Scenario, world: &World, max_side_px: usize) -> Image {
    let [sx, sy] = scenario.size_m;
    let px_per_m = (max_side_px as f64 / sx.max(sy)).min(100.0);
    let (w, h) = (
        ((sx * px_per_m).round() as usize).max(1),
        ((sy * px_per_m).round() as usize).max(1),
    );
    let mut img = Image::new(w, h, [0, 0, 0]);
    let columns: Vec<crate::world::Column> = (0..w * h)
        .map(|i| {
            let (col, row) = (i % w, i / w);
            let (x, y) = (
                (col as f64 + 0.5) / px_per_m,
                sy - (row as f64 + 0.5) / px_per_m,
            );
            world.column_at(x, y)
        })
        .collect();
    // Shade by height relative to the world's range, so that ramps and heightmaps read.
    let lo = columns
        .iter()
        .map(|c| c.visible_m)
        .fold(f64::INFINITY, f64::min);
    let hi = columns
        .iter()
        .map(|c| c.visible_m)
        .fold(f64::NEG_INFINITY, f64::max);
    let span = (hi - lo).max(0.5);
    let layer_of = |i: usize| columns[i].region.map_or(0, |r| r + 1);
    for (i, c) in columns.iter().enumerate() {
        let (col, row) = (i % w, i / w);
        let layer = layer_of(i);
        let mut shade = 0.75 + 0.35 * (c.visible_m - lo) / span;
        // Deeper water renders darker, so that a ford shows against a pool.
        if c.surface == Surface::Water {
            shade *= 1.6 - 1.5 * c.water_depth_m.min(0.4);
        }
        // Every region's border is drawn, so that patches that look alike (a covered hole among
        // plants, soft soil) still show where the file puts them.
        let border =
            (col + 1 < w && layer_of(i + 1) != layer) || (row + 1 < h && layer_of(i + w) != layer);
        if border {
            shade *= if c.surface == Surface::Obstacle {
                0.3
            } else {
                0.6
            };
        }
        img.rgb[i] = world
            .layer_color(layer)
            .map(|v| (f64::from(v) * shade).clamp(0.0, 255.0) as u8);
    }
    let to_px = |p: [f64; 2]| ((p[0] * px_per_m) as i64, ((sy - p[1]) * px_per_m) as i64);
    let r = &scenario.robot;
    let (gx, gy) = to_px(r.goal_m);
    let ring = (r.goal_tolerance_m * px_per_m).max(4.0);
    circle(&mut img, gx, gy, ring, ring + 2.0, [220, 30, 30]);
    circle(&mut img, gx, gy, 0.0, 2.0, [220, 30, 30]);
    let (sxp, syp) = to_px(r.start_m);
    let body = (r.body_width_m * px_per_m / 2.0).max(4.0);
    circle(&mut img, sxp, syp, 0.0, body, [30, 200, 60]);
    for k in 0..(body * 3.0) as i64 {
        let t = k as f64;
        let (hx, hy) = (
            sxp as f64 + t * r.start_heading_rad.cos(),
            syp as f64 - t * r.start_heading_rad.sin(),
        );
        for o in -1..=1 {
            img.set(hx as i64 + o, hy as i64, [255, 255, 255]);
            img.set(hx as i64, hy as i64 + o, [255, 255, 255]);
        }
    }
    img
}

fn circle(img: &mut Image, cx: i64, cy: i64, r_in: f64, r_out: f64, c: [u8; 3]) {
    let r = r_out.ceil() as i64;
    for dy in -r..=r {
        for dx in -r..=r {
            let d = ((dx * dx + dy * dy) as f64).sqrt();
            if d >= r_in && d <= r_out {
                img.set(cx + dx, cy + dy, c);
            }
        }
    }
}

/// A camera frame as one picture: colour on the left, depth on the right (near bright, far dark,
/// magenta where there is no return).
pub fn frame_view(frame: &RgbdFrame) -> Image {
    let (w, h) = (
        frame.intrinsics.width as usize,
        frame.intrinsics.height as usize,
    );
    let mut img = Image::new(2 * w, h, [0, 0, 0]);
    let max_d = frame.intrinsics.max_depth_m as f32;
    for row in 0..h {
        for col in 0..w {
            let i = row * w + col;
            img.rgb[row * 2 * w + col] = frame.rgb[i];
            let d = frame.depth_m[i];
            img.rgb[row * 2 * w + w + col] = if d.is_nan() {
                [200, 0, 200]
            } else {
                let v = (255.0 * (1.0 - (d / max_d).clamp(0.0, 1.0))) as u8;
                [v, v, v]
            };
        }
    }
    img
}

/// The oracle traversability grid (row 0 at `y = 0`) as a picture with north up: white where the
/// robot can stand, dark red where it would fall or collide.
pub fn oracle_view(width: usize, height: usize, grid: &[f32]) -> Image {
    let mut img = Image::new(width, height, [0, 0, 0]);
    for row in 0..height {
        for col in 0..width {
            let v = grid.get(row * width + col).copied().unwrap_or(0.0);
            let c = if v > 0.5 {
                [235, 235, 235]
            } else {
                [120, 20, 20]
            };
            img.rgb[(height - 1 - row) * width + col] = c;
        }
    }
    img
}
