//! One fixed, valid sample of every message type, shared by the golden, round-trip and
//! robustness tests. Changing a sample changes its golden file.

#![allow(dead_code)] // Each test binary uses a different subset.

use protocol::map::layer_names;
use protocol::*;

pub fn robot_pose() -> RobotPose {
    RobotPose {
        seq: 42,
        stamp_s: 12.5,
        x_m: 3.25,
        y_m: -1.5,
        z_m: 0.45,
        heading_rad: std::f64::consts::FRAC_PI_4,
        roll_rad: -0.01,
        pitch_rad: 0.02,
        forward_speed_mps: 0.6,
        yaw_rate_radps: -0.1,
    }
}

pub fn probe_request() -> ProbeRequest {
    ProbeRequest {
        probe_id: ProbeId(7),
        region_id: RegionId(3),
        class: SemanticClass::Water,
        area_m2: 1.75,
        target_x_m: 4.1,
        target_y_m: 0.3,
        bbox: BoundingBox {
            min_x_m: 4.0,
            min_y_m: -0.5,
            max_x_m: 5.5,
            max_y_m: 0.75,
        },
        outline_m: vec![[4.0, -0.5], [5.5, -0.5], [5.5, 0.75], [4.0, 0.75]],
        stamp_s: 13.0,
    }
}

pub fn probe_result() -> ProbeResult {
    ProbeResult {
        probe_id: ProbeId(7),
        region_id: RegionId(3),
        target_x_m: 4.1,
        target_y_m: 0.3,
        stamp_s: 15.25,
        sample_rate_hz: 100.0,
        force_samples_n: vec![0.0, 2.5, 11.0, 24.75, 31.5, 33.0, 32.5, 33.25],
        f_ext_n: 32.9,
        f_hard_n: 100.0,
        collapsibility: 0.671,
        verdict: Verdict::Impassable,
    }
}

pub fn probe_unreachable() -> ProbeUnreachable {
    ProbeUnreachable {
        region_id: RegionId(5),
        class: SemanticClass::Plants,
        target_x_m: 6.5,
        target_y_m: -2.25,
        reason: "no safe pose from which the arm reaches it (3 spots tried)".into(),
        stamp_s: 17.5,
    }
}

pub fn robot_status() -> RobotStatus {
    RobotStatus {
        stamp_s: 14.0,
        mode: RobotMode::WaitingForApproval,
        reason: "waiting for probe 7".into(),
        goal_id: Some(GoalId(2)),
        goal_reached: false,
        path_age_s: Some(0.4),
        last_path_seq: Some(19),
        probes_completed: 1,
        maps_published: 70,
        commands_obeyed: 4,
        commands_refused: 1,
    }
}

pub fn path_update() -> PathUpdate {
    PathUpdate {
        seq: 19,
        stamp_s: 13.6,
        map_seq: 68,
        goal_id: Some(GoalId(2)),
        plan: Plan::Planned {
            waypoints: vec![[3.25, -1.5], [3.3, -1.45], [4.0, -1.0], [8.0, 2.0]],
            cost: 7.125,
            length_m: 5.9,
        },
    }
}

pub fn path_update_no_path() -> PathUpdate {
    PathUpdate {
        seq: 20,
        stamp_s: 13.8,
        map_seq: 69,
        goal_id: Some(GoalId(2)),
        plan: Plan::NoPath {
            reason: "goal enclosed by impassable cells".into(),
        },
    }
}

pub fn goal() -> Goal {
    Goal {
        goal_id: GoalId(2),
        x_m: 8.0,
        y_m: 2.0,
        tolerance_m: 0.25,
    }
}

pub fn stop_command() -> StopCommand {
    StopCommand {
        stop: true,
        reason: "operator pressed stop".into(),
    }
}

pub fn probe_decision() -> ProbeDecision {
    ProbeDecision {
        probe_id: ProbeId(7),
        approved: true,
        decided_by: DecidedBy::Operator,
    }
}

pub fn operator_override() -> OperatorOverride {
    OperatorOverride {
        region_id: RegionId(3),
        verdict: Verdict::Traversable,
        stamp_s: 16.0,
        operator: "ada".into(),
    }
}

pub fn fence() -> Fence {
    Fence {
        keep_in: Some([[-5.0, -10.0], [40.0, 25.5]]),
        keep_out: vec![
            vec![[2.0, 3.0], [4.5, 3.0], [3.25, 5.0]],
            vec![[10.0, -2.0], [12.0, -2.0], [12.0, 1.5], [10.0, 1.5]],
        ],
    }
}

pub fn base_heartbeat() -> BaseHeartbeat {
    BaseHeartbeat {
        seq: 1234,
        stamp_s: 123.4,
    }
}

/// A 6 x 4 map with one layer of each kind, unknown cells included.
pub fn local_map() -> LocalMap {
    let (width, height) = (6u32, 4u32);
    let cells = (width * height) as usize;
    let nan = f32::NAN;
    let elevation: Vec<f32> = (0..cells)
        .map(|i| {
            if i % 7 == 3 {
                nan
            } else {
                0.1 + 0.0123 * i as f32
            }
        })
        .collect();
    let elevation_variance: Vec<f32> = (0..cells)
        .map(|i| match i % 7 {
            3 => nan,
            5 => 0.0,
            _ => 1e-4 * (1.0 + i as f32).powi(2),
        })
        .collect();
    let traversability: Vec<f32> = (0..cells)
        .map(|i| match i % 5 {
            0 => 1.0,
            1 => 0.0,
            2 => nan,
            _ => 0.5 + 0.01 * i as f32,
        })
        .collect();
    let raw: Vec<f32> = (0..cells)
        .map(|i| if i == 0 { nan } else { (i as f32).sqrt() })
        .collect();
    LocalMap {
        seq: 68,
        stamp_s: 13.5,
        capture_pose: Some(CapturePose {
            x_m: 3.25,
            y_m: -1.5,
            z_m: 0.45,
            heading_rad: 0.78,
        }),
        resolution_m: 0.05,
        origin_x_m: 3.1,
        origin_y_m: -1.6,
        width,
        height,
        layers: vec![
            MapLayer {
                name: layer_names::ELEVATION.into(),
                quantisation: Quantisation::ELEVATION,
                values: elevation,
            },
            MapLayer {
                name: layer_names::ELEVATION_VARIANCE.into(),
                quantisation: Quantisation::VARIANCE,
                values: elevation_variance,
            },
            MapLayer {
                name: layer_names::TRAVERSABILITY.into(),
                quantisation: Quantisation::UNIT_INTERVAL,
                values: traversability,
            },
            MapLayer {
                name: "debug/raw".into(),
                quantisation: Quantisation::Raw,
                values: raw,
            },
        ],
    }
}

/// Every sample, encoded, with the file name its golden copy has.
pub fn all_encoded() -> Vec<(&'static str, Vec<u8>)> {
    vec![
        ("robot_pose.json", encode(&robot_pose())),
        ("probe_request.json", encode(&probe_request())),
        ("probe_result.json", encode(&probe_result())),
        ("probe_unreachable.json", encode(&probe_unreachable())),
        ("robot_status.json", encode(&robot_status())),
        ("path_update.json", encode(&path_update())),
        ("path_update_no_path.json", encode(&path_update_no_path())),
        ("goal.json", encode(&goal())),
        ("stop_command.json", encode(&stop_command())),
        ("probe_decision.json", encode(&probe_decision())),
        ("operator_override.json", encode(&operator_override())),
        ("fence.json", encode(&fence())),
        ("base_heartbeat.json", encode(&base_heartbeat())),
        ("local_map.bin", encode(&local_map())),
    ]
}

/// Whether `a` and `b` hold the same values, NaN equal to NaN, within `tolerance(original)`.
pub fn assert_layer_close(
    name: &str,
    original: &[f32],
    decoded: &[f32],
    tolerance: impl Fn(f32) -> f32,
) {
    assert_eq!(original.len(), decoded.len(), "layer {name}: length");
    for (i, (&a, &b)) in original.iter().zip(decoded).enumerate() {
        if a.is_nan() {
            assert!(b.is_nan(), "layer {name}[{i}]: NaN came back as {b}");
        } else {
            assert!(
                (a - b).abs() <= tolerance(a),
                "layer {name}[{i}]: {a} came back as {b}"
            );
        }
    }
}

/// The tolerance that a layer's quantisation promises.
pub fn promised(quantisation: Quantisation) -> impl Fn(f32) -> f32 {
    move |v: f32| match quantisation {
        Quantisation::Raw => 0.0,
        // Half a step, plus the f32 rounding of the result.
        Quantisation::Linear { step } => step * 0.5 + v.abs() * 2.0 * f32::EPSILON,
        Quantisation::Log { rel_error } => v.abs() * (rel_error + 2.0 * f32::EPSILON),
        _ => f32::INFINITY,
    }
}
