//! The RGB-D camera: intrinsics, where it sits on the body, its frames and the driver trait.

use serde::{Deserialize, Serialize};

use crate::geometry::{RigidTransform, mat_vec};

/// Pinhole intrinsics of a depth-aligned colour + depth stream (RealSense style: the colour image
/// is registered to the depth image, so one set of intrinsics serves both).
///
/// Pixel `(u, v)` (column, row) has its centre at integer coordinates (OpenCV convention), so a
/// symmetric image has `cx = (width - 1) / 2`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraIntrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// Depths nearer than this are not returned (NaN).
    pub min_depth_m: f64,
    /// Depths farther than this are not returned (NaN).
    pub max_depth_m: f64,
}

impl CameraIntrinsics {
    /// Intrinsics of a symmetric pinhole with the given full fields of view.
    pub fn from_fov(
        width: u32,
        height: u32,
        hfov_rad: f64,
        vfov_rad: f64,
        min_depth_m: f64,
        max_depth_m: f64,
    ) -> Self {
        CameraIntrinsics {
            width,
            height,
            fx: f64::from(width) / 2.0 / (hfov_rad / 2.0).tan(),
            fy: f64::from(height) / 2.0 / (vfov_rad / 2.0).tan(),
            cx: (f64::from(width) - 1.0) / 2.0,
            cy: (f64::from(height) - 1.0) / 2.0,
            min_depth_m,
            max_depth_m,
        }
    }

    /// The D435-class default of the scenario contract: 424 x 240 px, 87 x 58 degrees, 0.3..6 m.
    pub fn d435_default() -> Self {
        Self::from_fov(424, 240, 87f64.to_radians(), 58f64.to_radians(), 0.3, 6.0)
    }

    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// The 3-D point in the camera optical frame of pixel `(u, v)` at depth `depth_m` (the
    /// z coordinate, as a RealSense reports it, not the range along the ray).
    pub fn deproject(&self, u: f64, v: f64, depth_m: f64) -> [f64; 3] {
        [
            (u - self.cx) / self.fx * depth_m,
            (v - self.cy) / self.fy * depth_m,
            depth_m,
        ]
    }

    /// The pixel `(u, v)` and depth of a point in the camera optical frame, if it lies in front.
    pub fn project(&self, p_in_camera: [f64; 3]) -> Option<(f64, f64, f64)> {
        let z = p_in_camera[2];
        if z <= 0.0 {
            return None;
        }
        Some((
            self.fx * p_in_camera[0] / z + self.cx,
            self.fy * p_in_camera[1] / z + self.cy,
            z,
        ))
    }
}

/// Where the camera sits on the body: the rigid transform `body_from_camera` (optical frame:
/// z forward, x right, y down; body frame: x forward, y left, z up).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraMount {
    pub body_from_camera: RigidTransform,
}

impl CameraMount {
    /// A camera looking along the body's x axis, tilted `pitch_down_rad` towards the ground.
    pub fn pitched_down(translation_in_body_m: [f64; 3], pitch_down_rad: f64) -> Self {
        // Optical axes expressed in the body frame when level: x_c = -y_b, y_c = -z_b, z_c = x_b.
        let level = [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]];
        // A positive rotation about the body's y (left) axis lowers the optical axis.
        let (s, c) = pitch_down_rad.sin_cos();
        let tilt = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]];
        let rotation = crate::geometry::mat_mul(&tilt, &level);
        CameraMount {
            body_from_camera: RigidTransform {
                rotation,
                translation_m: translation_in_body_m,
            },
        }
    }

    /// A point in the camera optical frame, expressed in the body frame.
    pub fn camera_to_body(&self, p_in_camera: [f64; 3]) -> [f64; 3] {
        self.body_from_camera.transform_point(p_in_camera)
    }

    /// The optical axis (camera z) in the body frame.
    pub fn optical_axis_in_body(&self) -> [f64; 3] {
        mat_vec(&self.body_from_camera.rotation, [0.0, 0.0, 1.0])
    }
}

/// One registered colour + depth frame.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbdFrame {
    /// Frame counter of the stream, from 0; a gap means frames were dropped (not polled in time).
    pub seq: u64,
    /// Capture time on the robot's clock.
    pub stamp_s: f64,
    pub intrinsics: CameraIntrinsics,
    /// Row-major depth (camera z) per pixel; NaN where there is no return.
    pub depth_m: Vec<f32>,
    /// Row-major colour per pixel.
    pub rgb: Vec<[u8; 3]>,
}

impl RgbdFrame {
    /// Depth of pixel `(u, v)`, `None` outside the image or without a return.
    pub fn depth_at(&self, u: u32, v: u32) -> Option<f32> {
        if u >= self.intrinsics.width || v >= self.intrinsics.height {
            return None;
        }
        let d = self.depth_m[v as usize * self.intrinsics.width as usize + u as usize];
        (!d.is_nan()).then_some(d)
    }
}

/// An RGB-D camera driver.
pub trait DepthCamera {
    fn intrinsics(&self) -> CameraIntrinsics;
    fn mount(&self) -> CameraMount;
    /// The newest frame captured since the last poll, if any (older unpolled frames are dropped,
    /// as a live stream would).
    fn poll_frame(&mut self) -> Option<RgbdFrame>;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_intrinsics_match_the_field_of_view() {
        let k = CameraIntrinsics::d435_default();
        let half_width_rad = (212.0f64 / k.fx).atan();
        assert!((half_width_rad.to_degrees() - 43.5).abs() < 1e-9);
        let (u, v, z) = k.project(k.deproject(10.0, 200.0, 2.5)).unwrap();
        assert!((u - 10.0).abs() < 1e-9 && (v - 200.0).abs() < 1e-9 && (z - 2.5).abs() < 1e-12);
    }

    #[test]
    fn pitched_mount_looks_forward_and_down() {
        let m = CameraMount::pitched_down([0.3, 0.0, 0.05], 35f64.to_radians());
        let axis = m.optical_axis_in_body();
        assert!(axis[0] > 0.8 && axis[2] < -0.5 && axis[1].abs() < 1e-12);
        // The image's right (camera x) is the body's right (-y).
        let right = m.body_from_camera.transform_vector([1.0, 0.0, 0.0]);
        assert!((right[1] + 1.0).abs() < 1e-12);
    }
}
