//! The robot agent: everything that runs on the robot. It sees the world only through the
//! hardware traits (`hardware::DepthCamera`, `ProbeArm`, `LeggedBase`), builds the local maps of
//! method.md 1-3 with the terrain core, runs the probing planner of method.md 5, plans its own
//! motion over its local map toward the base station's path, and talks to the base station
//! over Zenoh.
//!
//! Modules:
//! - [`segmenter`]: the `Segmenter` interface and the colour-index segmenter.
//! - [`perception`]: frame -> local map layers.
//! - [`probing`]: questionable regions, verdicts on the world lattice, where to probe.
//! - [`motion`]: the hard constraints, the local planner, the driver and the safety shield.
//! - [`mission`]: the mission machine (one state, one transition function).
//! - [`map_stream`]: what of each local map goes on the wire (keyframes and changed windows).
//! - [`agent`]: ties them together, free of networking.
//! - [`net`]: the Zenoh link (the only module that touches Zenoh).
//! - [`runner`]: the simulated robot's loop, in real time or in lockstep with the base station.
//!
//! Invariant: nothing in this crate's perception or probing reads the simulated world; the
//! simulator is only ever reached through the hardware traits.

pub mod agent;
pub mod analyze;
pub mod map_stream;
pub mod mission;
pub mod motion;
pub mod net;
pub mod perception;
pub mod probing;
pub mod runner;
pub mod segmenter;
