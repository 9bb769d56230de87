//! Rigid transforms in 3-D, written out by hand so that the interface crate stays dependency-free.
//!
//! Frames used across the project:
//! - world: x right (east), y up the map (north), z up; metres.
//! - body: x forward, y left, z up (REP-103); origin at the body centre.
//! - camera optical: z forward, x right, y down (RealSense / OpenCV convention).
//!
//! Names follow `target_from_source`: `world_from_body.transform_point(p_in_body)` is in the world.

use serde::{Deserialize, Serialize};

/// A 3x3 rotation matrix, row-major: `rotation[row][col]`.
pub type Rotation3 = [[f64; 3]; 3];

/// A rigid transform `target_from_source`: `p_target = rotation * p_source + translation_m`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RigidTransform {
    pub rotation: Rotation3,
    pub translation_m: [f64; 3],
}

impl RigidTransform {
    pub const IDENTITY: RigidTransform = RigidTransform {
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        translation_m: [0.0, 0.0, 0.0],
    };

    /// The pose of a body with the given position and roll, pitch, yaw (applied as
    /// `Rz(yaw) * Ry(pitch) * Rx(roll)`, REP-103: positive pitch lowers the nose, positive roll
    /// raises the left side).
    pub fn from_xyz_rpy(
        translation_m: [f64; 3],
        roll_rad: f64,
        pitch_rad: f64,
        yaw_rad: f64,
    ) -> Self {
        RigidTransform {
            rotation: rotation_from_rpy(roll_rad, pitch_rad, yaw_rad),
            translation_m,
        }
    }

    pub fn transform_point(&self, p: [f64; 3]) -> [f64; 3] {
        let r = mat_vec(&self.rotation, p);
        [
            r[0] + self.translation_m[0],
            r[1] + self.translation_m[1],
            r[2] + self.translation_m[2],
        ]
    }

    /// Rotates a direction (no translation).
    pub fn transform_vector(&self, v: [f64; 3]) -> [f64; 3] {
        mat_vec(&self.rotation, v)
    }

    /// `self * other`: if `self` is `a_from_b` and `other` is `b_from_c`, the result is `a_from_c`.
    pub fn compose(&self, other: &RigidTransform) -> RigidTransform {
        RigidTransform {
            rotation: mat_mul(&self.rotation, &other.rotation),
            translation_m: self.transform_point(other.translation_m),
        }
    }

    pub fn inverse(&self) -> RigidTransform {
        let rt = transpose(&self.rotation);
        let t = mat_vec(&rt, self.translation_m);
        RigidTransform {
            rotation: rt,
            translation_m: [-t[0], -t[1], -t[2]],
        }
    }
}

/// `Rz(yaw) * Ry(pitch) * Rx(roll)`.
pub fn rotation_from_rpy(roll_rad: f64, pitch_rad: f64, yaw_rad: f64) -> Rotation3 {
    let (sr, cr) = roll_rad.sin_cos();
    let (sp, cp) = pitch_rad.sin_cos();
    let (sy, cy) = yaw_rad.sin_cos();
    [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
}

pub fn mat_vec(m: &Rotation3, v: [f64; 3]) -> [f64; 3] {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

pub fn mat_mul(a: &Rotation3, b: &Rotation3) -> Rotation3 {
    let mut out = [[0.0; 3]; 3];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, cell) in row.iter_mut().enumerate() {
            *cell = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    out
}

pub fn transpose(m: &Rotation3) -> Rotation3 {
    [
        [m[0][0], m[1][0], m[2][0]],
        [m[0][1], m[1][1], m[2][1]],
        [m[0][2], m[1][2], m[2][2]],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: [f64; 3], b: [f64; 3]) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-12)
    }

    #[test]
    fn yaw_turns_forward_to_left() {
        let t =
            RigidTransform::from_xyz_rpy([1.0, 2.0, 3.0], 0.0, 0.0, std::f64::consts::FRAC_PI_2);
        assert!(close(t.transform_point([1.0, 0.0, 0.0]), [1.0, 3.0, 3.0]));
    }

    #[test]
    fn positive_pitch_lowers_the_nose() {
        let t = RigidTransform::from_xyz_rpy([0.0; 3], 0.0, 0.3, 0.0);
        assert!(t.transform_vector([1.0, 0.0, 0.0])[2] < 0.0);
    }

    #[test]
    fn inverse_undoes() {
        let t = RigidTransform::from_xyz_rpy([1.0, -2.0, 0.5], 0.1, -0.2, 2.0);
        let p = [0.3, 0.4, -0.7];
        assert!(close(t.inverse().transform_point(t.transform_point(p)), p));
        assert!(close(t.compose(&t.inverse()).transform_point(p), p));
    }
}
