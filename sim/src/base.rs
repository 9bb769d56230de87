//! The kinematic legged base: a unicycle at the commanded (clamped) velocity, standing on the
//! terrain with its four feet at the footprint's corners. Body height, roll and pitch follow from
//! the feet: the body stands `body_height_m` above the feet's mean height, tilted like the plane
//! through them.
//!
//! Odometry integrates the same motion with optional seeded drift (a distance scale error drawn
//! once, and a heading random walk per metre walked); off by default, it is exact.

use hardware::{BaseLimits, Odometry, RigidTransform, VelocityCommand};

use crate::rng::Rng;
use crate::scenario::OdometrySpec;
use crate::world::World;

/// The true state of the base.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaseState {
    pub x_m: f64,
    pub y_m: f64,
    pub z_m: f64,
    pub heading_rad: f64,
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub forward_mps: f64,
    pub yaw_rate_radps: f64,
    /// Front-left, front-right, rear-left, rear-right, on the support.
    pub feet_m: [[f64; 3]; 4],
    /// Distance the body centre walked, metres.
    pub distance_m: f64,
}

impl BaseState {
    pub fn world_from_body(&self) -> RigidTransform {
        RigidTransform::from_xyz_rpy(
            [self.x_m, self.y_m, self.z_m],
            self.roll_rad,
            self.pitch_rad,
            self.heading_rad,
        )
    }

    /// Angle between the body's up axis and the world's.
    pub fn tilt_rad(&self) -> f64 {
        (self.roll_rad.cos() * self.pitch_rad.cos())
            .clamp(-1.0, 1.0)
            .acos()
    }
}

/// The base and its odometry.
#[derive(Debug, Clone)]
pub struct BaseModel {
    pub limits: BaseLimits,
    pub state: BaseState,
    odometry: Odometry,
    drift: OdometrySpec,
    scale_error: f64,
    rng: Rng,
}

impl BaseModel {
    pub fn new(
        world: &World,
        limits: BaseLimits,
        start_m: [f64; 2],
        heading_rad: f64,
        drift: OdometrySpec,
        rng: Rng,
    ) -> Self {
        let mut rng = rng;
        let scale_error = drift.scale_error_std * rng.normal();
        let mut base = BaseModel {
            limits,
            state: BaseState {
                x_m: start_m[0],
                y_m: start_m[1],
                z_m: 0.0,
                heading_rad,
                roll_rad: 0.0,
                pitch_rad: 0.0,
                forward_mps: 0.0,
                yaw_rate_radps: 0.0,
                feet_m: [[0.0; 3]; 4],
                distance_m: 0.0,
            },
            odometry: Odometry::default(),
            drift,
            scale_error,
            rng,
        };
        base.settle(world);
        base.odometry = Odometry {
            stamp_s: 0.0,
            x_m: start_m[0],
            y_m: start_m[1],
            z_m: base.state.z_m,
            heading_rad,
            roll_rad: base.state.roll_rad,
            pitch_rad: base.state.pitch_rad,
            forward_speed_mps: 0.0,
            yaw_rate_radps: 0.0,
        };
        base
    }

    /// Feet at the footprint's corners, standing on the support.
    pub fn settle(&mut self, world: &World) {
        let s = &mut self.state;
        let (half_l, half_w) = (
            self.limits.body_length_m / 2.0,
            self.limits.body_width_m / 2.0,
        );
        let (sin_h, cos_h) = s.heading_rad.sin_cos();
        let corners = [
            [half_l, half_w],
            [half_l, -half_w],
            [-half_l, half_w],
            [-half_l, -half_w],
        ];
        for (foot, c) in s.feet_m.iter_mut().zip(corners) {
            let x = s.x_m + c[0] * cos_h - c[1] * sin_h;
            let y = s.y_m + c[0] * sin_h + c[1] * cos_h;
            *foot = [x, y, world.column_at(x, y).support_m];
        }
        let z = |i: usize| s.feet_m[i][2];
        let front = (z(0) + z(1)) / 2.0;
        let rear = (z(2) + z(3)) / 2.0;
        let left = (z(0) + z(2)) / 2.0;
        let right = (z(1) + z(3)) / 2.0;
        s.z_m = (front + rear) / 2.0 + self.limits.body_height_m;
        // REP-103: positive pitch lowers the nose, positive roll raises the left side.
        s.pitch_rad = (rear - front).atan2(self.limits.body_length_m);
        s.roll_rad = (left - right).atan2(self.limits.body_width_m);
    }

    /// Advances the base by `dt_s` at the (clamped) command.
    pub fn step(&mut self, world: &World, cmd: VelocityCommand, dt_s: f64, now_s: f64) {
        let cmd = cmd.clamped(&self.limits);
        let s = &mut self.state;
        // Midpoint heading integration keeps arcs accurate at 100 Hz.
        let dh = cmd.yaw_rate_radps * dt_s;
        let mid = s.heading_rad + dh / 2.0;
        let ds = cmd.forward_mps * dt_s;
        s.x_m += ds * mid.cos();
        s.y_m += ds * mid.sin();
        s.heading_rad = wrap_angle(s.heading_rad + dh);
        s.forward_mps = cmd.forward_mps;
        s.yaw_rate_radps = cmd.yaw_rate_radps;
        s.distance_m += ds.abs();
        self.settle(world);

        let o = &mut self.odometry;
        let ds_odom = ds * (1.0 + self.scale_error);
        let walk = if self.drift.heading_drift_rad_per_sqrt_m > 0.0 && ds != 0.0 {
            self.drift.heading_drift_rad_per_sqrt_m * ds.abs().sqrt() * self.rng.normal()
        } else {
            0.0
        };
        let mid_odom = o.heading_rad + dh / 2.0;
        o.x_m += ds_odom * mid_odom.cos();
        o.y_m += ds_odom * mid_odom.sin();
        o.heading_rad = wrap_angle(o.heading_rad + dh + walk);
        // Height and attitude come from the legs and the IMU, which do not drift here.
        o.z_m = self.state.z_m;
        o.roll_rad = self.state.roll_rad;
        o.pitch_rad = self.state.pitch_rad;
        o.forward_speed_mps = cmd.forward_mps;
        o.yaw_rate_radps = cmd.yaw_rate_radps;
        o.stamp_s = now_s;
    }

    pub fn odometry(&self) -> Odometry {
        self.odometry
    }

    /// The feet as the robot knows them: the true feet relative to the body, placed at the
    /// odometry pose.
    pub fn feet_in_odometry(&self) -> [[f64; 3]; 4] {
        let body_from_world = self.state.world_from_body().inverse();
        let odom_from_body = self.odometry.world_from_body();
        self.state
            .feet_m
            .map(|f| odom_from_body.transform_point(body_from_world.transform_point(f)))
    }
}

pub fn wrap_angle(a: f64) -> f64 {
    let r = a.rem_euclid(std::f64::consts::TAU);
    if r > std::f64::consts::PI {
        r - std::f64::consts::TAU
    } else {
        r
    }
}
