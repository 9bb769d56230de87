//! Shared helpers for the multi-process tests in `tests/tests/`: starting the real binaries,
//! waiting with bounded timeouts, and reading their result files.
//!
//! The end-to-end tests arrive with the end-to-end issue; this crate exists so that the workspace
//! layout is the final one from the start.
