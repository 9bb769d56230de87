//! The global map on disk: `global_map.npz` (every layer, `protocol::mapfile`), and the ROS
//! `map_server` pair `global_map.yaml` + `global_map.pgm` of the planning layer. Saved on demand
//! (console, `POST /api/v1/map/save`), every `persist.snapshot_interval_s`, and on shutdown;
//! `serve` loads the `.npz` again when it starts (unless `--fresh-map`).
//!
//! Invariant: every file is written to a temporary name beside it, synced, and renamed over the
//! old one, so a crash at any moment leaves either the previous save or the new one, never a
//! torn file.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use protocol::mapfile::{MapFile, ros_map};

use sim::files::write_atomically;

use crate::global_map::PLANNING;

pub const NPZ_NAME: &str = "global_map.npz";
pub const YAML_NAME: &str = "global_map.yaml";
pub const PGM_NAME: &str = "global_map.pgm";

/// What a save wrote.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SavedMap {
    pub npz: PathBuf,
    pub yaml: PathBuf,
    pub pgm: PathBuf,
    /// The global map's `seq` at the save.
    pub seq: u64,
    pub npz_bytes: usize,
    pub took_ms: f64,
}

/// Writes the three files into `dir` (created if missing). `impassable_threshold`: the planner's
/// (a cell at or below it is occupied in the ROS map).
pub fn save(file: &MapFile, dir: &Path, impassable_threshold: f64) -> anyhow::Result<SavedMap> {
    let started = Instant::now();
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let dir = dir.canonicalize().unwrap_or_else(|_| dir.to_path_buf());
    let npz_bytes = file.to_npz().context("encoding the map")?;
    let ros =
        ros_map(file, PLANNING, PGM_NAME, impassable_threshold).context("exporting the ROS map")?;
    let (npz, yaml, pgm) = (dir.join(NPZ_NAME), dir.join(YAML_NAME), dir.join(PGM_NAME));
    // The image before the YAML that names it.
    write_atomically(&pgm, &ros.pgm).with_context(|| format!("writing {}", pgm.display()))?;
    write_atomically(&yaml, ros.yaml.as_bytes())
        .with_context(|| format!("writing {}", yaml.display()))?;
    write_atomically(&npz, &npz_bytes).with_context(|| format!("writing {}", npz.display()))?;
    Ok(SavedMap {
        npz,
        yaml,
        pgm,
        seq: file
            .extra
            .get("seq")
            .and_then(serde_json::Value::as_u64)
            .unwrap_or(0),
        npz_bytes: npz_bytes.len(),
        took_ms: started.elapsed().as_secs_f64() * 1e3,
    })
}

/// Reads a `.npz` map file.
pub fn load(path: &Path) -> anyhow::Result<MapFile> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    MapFile::from_npz(&bytes).with_context(|| format!("in {}", path.display()))
}
