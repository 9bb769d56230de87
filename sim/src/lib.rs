//! The simulator: a world loaded from a scenario file and the robot's hardware in it.

pub mod rng;
pub mod scenario;
pub mod world;
