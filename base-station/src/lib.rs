//! The terraprobe base station: the operator's process. It fuses every robot's local maps into
//! one global map, plans each robot's path on it, runs mission control (goals, stop, probe
//! approval, operator overrides), and serves the browser console.
//!
//! Pure core, thin adapters:
//! - [`state`]: the core, [`state::Station`]: mission state driven by plain calls, time passed in.
//! - [`global_map`]: the fused global map and the planning layer (method.md 4).
//! - [`planning`]: windowed planning on the global map (method.md 6).
//! - [`config`]: the one TOML configuration file.
//! - [`net`]: the Zenoh adapter (subscriptions, presence, commands, heartbeat).
//! - [`api`]: the axum adapter, the console's HTTP + WebSocket API (`docs/console-api.md`).
//! - [`hub`]: the shared core between the adapters, and the console's update fan-out.
//! - [`record`]: the Rerun recording.
//! - [`persist`]: the global map on disk (`.npz` and a ROS map), written atomically.
//! - [`saved`]: each robot's mission as saved beside the map, read back checked field by field.
//! - [`mission`]: simulated missions end to end (`demo`, `run`, `suite`): the base station here,
//!   a simulated robot agent as a separate process.
//! - [`sweep`]: robustness sweeps (`suite`): every scenario over many seeds, judged against its
//!   expected outcome.

pub mod api;
pub mod config;
pub mod fixtures;
pub mod global_map;
pub mod hub;
pub mod mission;
pub mod net;
pub mod persist;
pub mod planning;
pub mod record;
pub mod saved;
pub mod state;
pub mod sweep;

/// The process's allocator: the system's, counting the bytes it holds live, so that
/// `/api/health` can say what the base station itself holds (`heap_bytes`). The resident set
/// the kernel reports also counts what the allocator keeps of freed memory (glibc's per-thread
/// arenas rise to a plateau over tens of minutes), which says nothing of a leak.
#[global_allocator]
static HEAP: cap::Cap<std::alloc::System> = cap::Cap::new(std::alloc::System, usize::MAX);

/// Bytes the base station holds allocated right now.
pub fn heap_bytes() -> usize {
    HEAP.allocated()
}

/// Resolves on Ctrl-C (SIGINT) or SIGTERM (what `kill`, systemd and a closing terminal send), so
/// that every way of stopping the base station saves the map and stops its simulated robot.
pub async fn shutdown_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}
