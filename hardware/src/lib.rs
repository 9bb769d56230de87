//! The hardware interface of the robot: the traits that a real robot's drivers and the simulator
//! both implement, and the plain frame types that flow through them. The crate is pure (no I/O,
//! no simulator knowledge), so that the robot agent depends on it and never on `sim`: the agent's
//! perception only ever receives a `&mut dyn DepthCamera`, a `&mut dyn ProbeArm` and a
//! `&mut dyn LeggedBase`.
//!
//! Modules:
//! - [`geometry`]: rigid transforms and the frame conventions (body: x forward, y left, z up;
//!   camera optical frame: z forward, x right, y down; world: x right, y up, z up).
//! - [`camera`]: [`CameraIntrinsics`], [`CameraMount`], [`RgbdFrame`] and the [`DepthCamera`] trait.
//! - [`arm`]: [`ArmGeometry`] with the inverse and forward kinematics shared by the agent's arm
//!   controller and the simulator, and the [`ProbeArm`] trait.
//! - [`base`]: [`BaseLimits`], [`VelocityCommand`], [`Odometry`] and the [`LeggedBase`] trait.
//! - [`body`]: [`Body`], the one body model (box, feet, limits, arm reach) that the agent's
//!   planners and its safety shield share, and [`Pose2`] with the unicycle motion.
//! - [`time`]: [`Nanos`], integer time, and [`Schedule`] for things due at a rate.

pub mod arm;
pub mod base;
pub mod body;
pub mod camera;
pub mod geometry;
pub mod time;

pub use arm::{ArmError, ArmGeometry, ArmJoints, ProbeArm, ProbeReading, ProbeStatus, ReachError};
pub use base::{BaseLimits, LeggedBase, Odometry, VelocityCommand};
pub use body::{Body, OrientedBox, Pose2, wrap_angle};
pub use camera::{CameraIntrinsics, CameraMount, DepthCamera, RgbdFrame};
pub use geometry::RigidTransform;
pub use time::{Nanos, Schedule};
