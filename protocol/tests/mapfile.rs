//! Map files (`protocol::mapfile`) as other tools wrote them: files of the hand-written zip
//! writer of this module and of numpy still load, value for value.

// Tests may unwrap: a panic is the failure report.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use protocol::mapfile::MapFile;
use serde_json::Map;

/// The map of the fixtures in `tests/mapfiles/`: NaN, 0, 0.04, 0.5, 1 in turn, and a ramp.
fn sample() -> MapFile {
    let (w, h) = (7, 5);
    let t: Vec<f32> = (0..w * h)
        .map(|i| [f32::NAN, 0.0, 0.04, 0.5, 1.0][i % 5])
        .collect();
    let e: Vec<f32> = (0..w * h).map(|i| i as f32 * 0.125 - 1.0).collect();
    let mut extra = Map::new();
    extra.insert("seq".into(), 42.into());
    extra.insert("note".into(), "h\u{e9}llo \u{1F916}".into());
    MapFile {
        resolution_m: 0.05,
        width: w,
        height: h,
        origin_x_m: -3.25,
        origin_y_m: 1.5,
        layers: vec![("traversability".into(), t), ("elevation".into(), e)],
        extra,
    }
}

fn bits(values: &[f32]) -> Vec<u32> {
    values.iter().map(|v| v.to_bits()).collect()
}

fn assert_same_map(a: &MapFile, b: &MapFile) {
    assert_eq!(
        (
            a.width,
            a.height,
            a.resolution_m,
            a.origin_x_m,
            a.origin_y_m
        ),
        (
            b.width,
            b.height,
            b.resolution_m,
            b.origin_x_m,
            b.origin_y_m
        )
    );
    let names = |f: &MapFile| f.layers.iter().map(|(n, _)| n.clone()).collect::<Vec<_>>();
    assert_eq!(names(a), names(b));
    for ((name, x), (_, y)) in a.layers.iter().zip(&b.layers) {
        assert_eq!(bits(x), bits(y), "layer {name}");
    }
    assert_eq!(a.extra, b.extra);
}

/// Maps saved before the zip and npyz crates (the hand-written writer of this module, at
/// commit 90a9f63), and by numpy 2.4 (`savez_compressed` of float32, `savez` of float64),
/// still load, value for value.
#[test]
fn files_of_earlier_writers_and_of_numpy_still_load() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/mapfiles");
    for name in [
        "hand-written-zip-v1.npz",
        "numpy-savez-compressed.npz",
        "numpy-savez-float64.npz",
    ] {
        let bytes = std::fs::read(dir.join(name)).unwrap();
        let file = MapFile::from_npz(&bytes).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_same_map(&file, &sample());
    }
}
