//! The terrain core of terraprobe: every algorithm of the method (see `../shared/method.md`) as
//! plain functions over plain data.
//!
//! Invariant: this crate does no I/O, knows nothing of Zenoh, tokio or the simulator, and never
//! reads a clock; where time matters it is passed in as an argument.

pub mod collapsibility;
pub mod config;
pub mod elevation;
pub mod grid_map;
pub mod planner;
pub mod regions;
pub mod registration;
pub mod semantics;
pub mod slope;
pub mod step;
pub mod traversability;
