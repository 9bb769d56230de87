//! Message builders for tests and benchmarks (and, later, demos): a local map from a closure,
//! a pose, a probe request and result.

use protocol::{
    BoundingBox, LocalMap, MapLayer, ProbeId, ProbeRequest, ProbeResult, Quantisation, RegionId,
    RobotPose, SemanticClass, Verdict,
};

/// A `width x height` local map at `resolution_m` whose lower-left corner is `origin_m`, with
/// one layer per name; `value(layer, x_m, y_m)` gives each cell's value at its centre (NaN:
/// unknown).
pub fn local_map(
    seq: u64,
    stamp_s: f64,
    resolution_m: f64,
    origin_m: [f64; 2],
    size: [u32; 2],
    layers: &[&str],
    value: impl Fn(&str, f64, f64) -> f32,
) -> LocalMap {
    let [width, height] = size;
    let layers = layers
        .iter()
        .map(|&name| {
            let mut values = Vec::with_capacity((width * height) as usize);
            for y in 0..height {
                for x in 0..width {
                    let cx = origin_m[0] + (f64::from(x) + 0.5) * resolution_m;
                    let cy = origin_m[1] + (f64::from(y) + 0.5) * resolution_m;
                    values.push(value(name, cx, cy));
                }
            }
            MapLayer {
                name: name.to_owned(),
                quantisation: Quantisation::Raw,
                values,
            }
        })
        .collect();
    LocalMap {
        seq,
        stamp_s,
        capture_pose: None,
        resolution_m,
        origin_x_m: origin_m[0],
        origin_y_m: origin_m[1],
        width,
        height,
        layers,
    }
}

pub fn pose(seq: u64, stamp_s: f64, x_m: f64, y_m: f64) -> RobotPose {
    RobotPose {
        seq,
        stamp_s,
        x_m,
        y_m,
        z_m: 0.0,
        heading_rad: 0.0,
        roll_rad: 0.0,
        pitch_rad: 0.0,
        forward_speed_mps: 0.0,
        yaw_rate_radps: 0.0,
    }
}

/// A request to probe the square region `min..max`.
pub fn probe_request(
    probe_id: u64,
    region_id: u64,
    stamp_s: f64,
    min: [f64; 2],
    max: [f64; 2],
) -> ProbeRequest {
    ProbeRequest {
        probe_id: ProbeId(probe_id),
        region_id: RegionId(region_id),
        class: SemanticClass::Plants,
        area_m2: (max[0] - min[0]) * (max[1] - min[1]),
        target_x_m: (min[0] + max[0]) / 2.0,
        target_y_m: (min[1] + max[1]) / 2.0,
        bbox: BoundingBox {
            min_x_m: min[0],
            min_y_m: min[1],
            max_x_m: max[0],
            max_y_m: max[1],
        },
        outline_m: vec![
            [min[0], min[1]],
            [max[0], min[1]],
            [max[0], max[1]],
            [min[0], max[1]],
        ],
        stamp_s,
    }
}

pub fn probe_result(
    probe_id: u64,
    region_id: u64,
    stamp_s: f64,
    at: [f64; 2],
    f_ext_n: f64,
) -> ProbeResult {
    let f_hard_n = 100.0;
    let c = ((f_hard_n - f_ext_n) / f_hard_n).clamp(0.0, 1.0);
    ProbeResult {
        probe_id: ProbeId(probe_id),
        region_id: RegionId(region_id),
        target_x_m: at[0],
        target_y_m: at[1],
        stamp_s,
        sample_rate_hz: 100.0,
        force_samples_n: vec![f_ext_n as f32; 10],
        f_ext_n,
        f_hard_n,
        collapsibility: c,
        verdict: if c > 0.5 {
            Verdict::Impassable
        } else {
            Verdict::Traversable
        },
    }
}
