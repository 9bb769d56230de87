//! What the issue asks to be shown: the camera's geometry and noise, water drop-outs, the probe's
//! forces, every outcome, and bit-for-bit determinism. Frames are small (sensors override) where
//! only statistics matter, so that the unoptimised test build stays quick.

// Test helpers outside `#[test]` functions unwrap too: a failure there is a failed test.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use hardware::{DepthCamera, LeggedBase, ProbeArm, ProbeStatus, VelocityCommand};
use sim::outcome::OutcomeKind;
use sim::scenario::Scenario;
use sim::{SimOptions, Simulator};

/// A 20 x 10 m world, robot at (2, 5) facing +x, goal far away, with `extra` appended.
fn scenario(extra: &str) -> Scenario {
    let text = format!(
        "name = \"t\"\nsize_m = [20.0, 10.0]\nseed = 5\n[robot]\nstart_m = [2.0, 5.0]\ngoal_m = [19.0, 9.0]\n{extra}"
    );
    Scenario::from_toml_str(&text, Path::new("test.toml"), Path::new(".")).unwrap()
}

fn region(name: &str, min: [f64; 2], max: [f64; 2], body: &str) -> String {
    format!(
        "[[region]]\nname = \"{name}\"\nshape = {{ rect = {{ min_m = [{}, {}], max_m = [{}, {}] }} }}\n{body}\n",
        min[0], min[1], max[0], max[1]
    )
}

fn no_camera(s: Scenario) -> Simulator {
    Simulator::with_options(
        s,
        None,
        SimOptions {
            render_camera: false,
            ..Default::default()
        },
    )
}

const SMALL_CAMERA: &str = "[sensors.camera]\nwidth = 212\nheight = 120\n";

/// Depth of each pixel's ray on the plane z = 0, from the hardware's own geometry.
fn analytic_plane_depth(sim: &mut Simulator) -> Vec<Option<f64>> {
    let hw = sim.hardware();
    let k = hw.intrinsics();
    let world_from_camera = hw
        .odometry()
        .world_from_body()
        .compose(&hw.mount().body_from_camera);
    let mut out = Vec::new();
    for v in 0..k.height {
        for u in 0..k.width {
            let p = k.deproject(f64::from(u), f64::from(v), 1.0);
            let dir = world_from_camera.transform_vector(p);
            let o = world_from_camera.translation_m;
            out.push((dir[2] < 0.0).then(|| o[2] / -dir[2]));
        }
    }
    out
}

#[test]
fn camera_sees_flat_ground_at_the_analytic_depth_within_the_noise_model() {
    let mut sim = Simulator::new(scenario(SMALL_CAMERA), None);
    let expected = analytic_plane_depth(&mut sim);
    let frame = sim.hardware().poll_frame().expect("a frame at t = 0");
    assert_eq!(frame.seq, 0);
    assert_eq!(frame.stamp_s, 0.0);
    let (mut n, mut sum, mut sum_sq, mut outliers) = (0usize, 0.0, 0.0, 0usize);
    for (d, e) in frame.depth_m.iter().zip(&expected) {
        match e {
            Some(z) if (0.3..=6.0).contains(z) => {
                assert!(!d.is_nan(), "missing return at depth {z}");
                let sigma = 0.01 * z * z;
                let err = (f64::from(*d) - z) / sigma;
                if err.abs() > 4.0 {
                    outliers += 1;
                }
                n += 1;
                sum += err;
                sum_sq += err * err;
            }
            // Outside the depth range (nearer than 0.3 m or farther than 6 m): no return.
            _ => {}
        }
    }
    let mean = sum / n as f64;
    let std = (sum_sq / n as f64 - mean * mean).sqrt();
    assert!(n > frame.depth_m.len() / 2, "only {n} returns");
    assert!(mean.abs() < 0.05, "mean normalised error {mean}");
    assert!((std - 1.0).abs() < 0.08, "normalised std {std}");
    assert!(outliers < n / 1000 + 2, "{outliers} outliers");
    // Soil colour (flat ground: one shade) with noise of std-dev 8 per channel.
    for ch in 0..3 {
        let vals: Vec<f64> = frame.rgb.iter().map(|c| f64::from(c[ch])).collect();
        let m = vals.iter().sum::<f64>() / vals.len() as f64;
        let sd = (vals.iter().map(|v| (v - m).powi(2)).sum::<f64>() / vals.len() as f64).sqrt();
        assert!(
            (7.0..9.0).contains(&sd),
            "channel {ch}: colour noise std {sd}"
        );
        if ch == 0 {
            assert!((90.0..140.0).contains(&m), "mean red {m}");
        }
    }
}

#[test]
fn full_size_frame_has_the_contract_intrinsics() {
    let mut sim = Simulator::new(scenario(""), None);
    let frame = sim.hardware().poll_frame().unwrap();
    assert_eq!(
        (frame.intrinsics.width, frame.intrinsics.height),
        (424, 240)
    );
    assert_eq!(frame.depth_m.len(), 424 * 240);
    assert_eq!(frame.rgb.len(), 424 * 240);
    let hfov = 2.0 * (212.0 / frame.intrinsics.fx).atan();
    assert!((hfov.to_degrees() - 87.0).abs() < 1e-9);
    // The bottom row looks 35 + 29 = 64 degrees down from 0.45 m: no return nearer than 0.3 m.
    assert!(
        frame
            .depth_m
            .iter()
            .filter(|d| !d.is_nan())
            .all(|d| (0.3..=6.5).contains(d))
    );
}

#[test]
fn water_drops_about_thirty_percent_of_returns() {
    let water = region(
        "pond",
        [2.9, 0.0],
        [20.0, 10.0],
        "surface = \"water\"\ndepth_m = 0.5",
    );
    let mut sim = Simulator::new(scenario(&format!("{water}{SMALL_CAMERA}")), None);
    let expected = analytic_plane_depth(&mut sim);
    let frame = sim.hardware().poll_frame().unwrap();
    let (mut water_px, mut missing) = (0usize, 0usize);
    let world_from_camera = {
        let hw = sim.hardware();
        hw.odometry()
            .world_from_body()
            .compose(&hw.mount().body_from_camera)
    };
    let k = frame.intrinsics;
    for (i, e) in expected.iter().enumerate() {
        let Some(z) = e else { continue };
        if !(0.35..=5.5).contains(z) {
            continue;
        }
        let (u, v) = ((i % k.width as usize) as f64, (i / k.width as usize) as f64);
        let p = world_from_camera.transform_point(k.deproject(u, v, *z));
        if p[0] > 3.0 && p[1] > 0.1 && p[1] < 9.9 {
            water_px += 1;
            missing += usize::from(frame.depth_m[i].is_nan());
        }
    }
    let fraction = missing as f64 / water_px as f64;
    assert!(water_px > 2000, "{water_px} water pixels");
    assert!((0.25..=0.35).contains(&fraction), "dropped {fraction}");
    // Water renders dark blue.
    let blue = frame.rgb[10 * k.width as usize + k.width as usize / 2];
    assert!(blue[2] > blue[0] && blue[2] > blue[1], "{blue:?}");
}

/// Probes the ground 0.6 m ahead and returns the mean force of the last second.
fn probe_ahead(extra: &str) -> f32 {
    probe_ahead_reading(extra)
        .mean_force_over_last_s(1.0)
        .unwrap()
}

/// Probes the ground 0.6 m ahead (aimed at the ground the robot stands on) and returns the
/// reading.
fn probe_ahead_reading(extra: &str) -> hardware::ProbeReading {
    let mut sim = no_camera(scenario(extra));
    let hw = sim.hardware();
    let joints = hw.geometry().joints_for_target([0.6, 0.0, -0.4]).unwrap();
    hw.start_probe(joints).unwrap();
    assert_eq!(hw.start_probe(joints), Err(hardware::ArmError::Busy));
    sim.step(1.0);
    assert!(
        matches!(sim.hardware().poll(), ProbeStatus::Probing { elapsed_s } if (elapsed_s - 1.0).abs() < 1e-6)
    );
    sim.step(2.05);
    assert!(sim.outcome().is_none(), "{:?}", sim.outcome());
    match sim.hardware().poll() {
        ProbeStatus::Done(reading) => {
            assert_eq!(reading.force_samples_n.len(), 300);
            assert_eq!(reading.sample_rate_hz, 100.0);
            assert!(
                reading
                    .force_samples_n
                    .iter()
                    .all(|f| (0.0..=450.0).contains(f))
            );
            assert!(matches!(sim.hardware().poll(), ProbeStatus::Idle));
            reading
        }
        other => panic!("probe not done: {other:?}"),
    }
}

#[test]
fn probing_reads_the_contract_forces() {
    let hard = probe_ahead("");
    assert!((hard - 100.0).abs() <= 3.0, "default ground read {hard} N");
    let soft = probe_ahead(&region(
        "soft",
        [2.45, 4.0],
        [3.5, 6.0],
        "surface = \"soil\"\nstiffness_n_per_m = 800",
    ));
    assert!((soft - 16.0).abs() <= 2.0, "soft soil read {soft} N");
    let deep = probe_ahead(&region(
        "deep",
        [2.45, 4.0],
        [3.5, 6.0],
        "surface = \"water\"\ndepth_m = 0.5",
    ));
    assert!(deep < 2.0, "deep water read {deep} N");
    let shallow = probe_ahead(&region(
        "shallow",
        [2.45, 4.0],
        [3.5, 6.0],
        "surface = \"water\"\ndepth_m = 0.1",
    ));
    assert!(
        (shallow - 100.0).abs() <= 3.0,
        "shallow water over hard ground read {shallow} N"
    );
    let canopy = probe_ahead(&region(
        "plants",
        [2.45, 4.0],
        [3.5, 6.0],
        "surface = \"plants\"\ncanopy_m = 0.15",
    ));
    assert!(
        (canopy - 102.0).abs() <= 3.0,
        "plants on hard soil read {canopy} N"
    );
    let hole = probe_ahead(&region(
        "hole",
        [2.45, 4.0],
        [3.5, 6.0],
        "surface = \"plants\"\nstiffness_n_per_m = 0\ncanopy_m = 0.1",
    ));
    assert!((hole - 2.0).abs() <= 1.5, "covered hole read {hole} N");
    let tall = probe_ahead(&region(
        "tall",
        [2.45, 4.0],
        [3.5, 6.0],
        "surface = \"plants\"\ncanopy_m = 0.3",
    ));
    assert!(
        (tall - 2.0).abs() <= 1.5,
        "tall canopy (support 0.3 m down) read {tall} N"
    );
    let rock = probe_ahead(&region(
        "boulder",
        [2.45, 4.0],
        [3.5, 6.0],
        "surface = \"obstacle\"\nheight_m = 0.1",
    ));
    assert!(rock > 440.0, "obstacle read {rock} N");
}

#[test]
fn the_reading_tells_where_the_tip_stopped() {
    let geometry = hardware::ArmGeometry::default();
    let tip = |extra: &str| {
        let r = probe_ahead_reading(extra);
        geometry.tip_in_body(r.joints, r.tip_travel_m.expect("the tip met something"))
    };
    // On hard ground, at the aim.
    let [x, y, z] = tip("");
    assert!((x - 0.6).abs() < 2e-3 && y.abs() < 1e-9 && (z + 0.4).abs() < 2e-3);
    // Under 0.1 m of water the bottom is met 0.1 m lower, past the aim along the arm's line.
    let [x, _, z] = tip(&region(
        "shallow",
        [2.45, 4.0],
        [3.5, 6.0],
        "surface = \"water\"\ndepth_m = 0.1",
    ));
    assert!((z + 0.5).abs() < 2e-3, "tip at z = {z}");
    assert!(x > 0.65, "tip at x = {x}");
    // In deep water the tip gives up 0.15 m below the surface.
    let [_, _, z] = tip(&region(
        "deep",
        [2.45, 4.0],
        [3.5, 6.0],
        "surface = \"water\"\ndepth_m = 0.5",
    ));
    assert!((z + 0.55).abs() < 2e-3, "tip at z = {z}");
}

#[test]
fn probe_is_refused_while_moving_or_out_of_limits() {
    let mut sim = no_camera(scenario(""));
    let hw = sim.hardware();
    let joints = hw.geometry().joints_for_target([0.6, 0.0, -0.4]).unwrap();
    hw.command_velocity(VelocityCommand {
        forward_mps: 0.2,
        yaw_rate_radps: 0.0,
    });
    assert_eq!(hw.start_probe(joints), Err(hardware::ArmError::BaseMoving));
    sim.step(0.5);
    sim.hardware().command_velocity(VelocityCommand::STOP);
    // The base needs a tick to come to rest.
    assert_eq!(
        sim.hardware().start_probe(joints),
        Err(hardware::ArmError::BaseMoving)
    );
    sim.step(0.01);
    let bad = hardware::ArmJoints {
        yaw_rad: 3.0,
        pitch_rad: 0.5,
    };
    assert!(matches!(
        sim.hardware().start_probe(bad),
        Err(hardware::ArmError::OutOfReach(_))
    ));
    sim.hardware().start_probe(joints).unwrap();
    // Commands during a probe are discarded: the robot stands still.
    sim.hardware().command_velocity(VelocityCommand {
        forward_mps: 0.4,
        yaw_rate_radps: 0.0,
    });
    let before = sim.hardware().odometry();
    sim.step(1.0);
    assert_eq!(sim.hardware().odometry().x_m, before.x_m);

    // The same through separate devices: the arm sees the base move from its last odometry.
    let mut sim = no_camera(scenario(""));
    let (_, _, base) = sim.hardware().parts();
    base.command_velocity(VelocityCommand {
        forward_mps: 0.3,
        yaw_rate_radps: 0.0,
    });
    sim.step(0.1);
    let (_, arm, _) = sim.hardware().parts();
    assert_eq!(arm.start_probe(joints), Err(hardware::ArmError::BaseMoving));
}

/// Walks straight ahead at `speed` until the run ends (at most `max_s`).
fn walk(extra: &str, speed: f64, max_s: f64) -> (OutcomeKind, String, f64) {
    let mut sim = no_camera(scenario(extra));
    sim.hardware().command_velocity(VelocityCommand {
        forward_mps: speed,
        yaw_rate_radps: 0.0,
    });
    let mut t = 0.0;
    while t < max_s {
        if let Some(o) = sim.step(0.1) {
            return (o.kind, o.reason.clone(), o.time_s);
        }
        t += 0.1;
    }
    panic!("no outcome after {max_s} s");
}

#[test]
fn each_outcome_fires() {
    let check = |extra: &str, speed: f64, kind: OutcomeKind, reason: &str| {
        let (k, why, _) = walk(extra, speed, 30.0);
        assert_eq!(k, kind, "{why}");
        assert!(why.contains(reason), "{why:?} lacks {reason:?}");
    };
    check(
        &region(
            "pond",
            [4.0, 0.0],
            [6.0, 10.0],
            "surface = \"water\"\ndepth_m = 0.5",
        ),
        0.4,
        OutcomeKind::Fell,
        "in water 0.50 m deep",
    );
    check(
        &region(
            "mud",
            [4.0, 0.0],
            [6.0, 10.0],
            "surface = \"soil\"\nstiffness_n_per_m = 800",
        ),
        0.4,
        OutcomeKind::Fell,
        "support of 800 N/m",
    );
    check(
        &region(
            "hole",
            [4.0, 0.0],
            [6.0, 10.0],
            "surface = \"plants\"\nstiffness_n_per_m = 0",
        ),
        0.4,
        OutcomeKind::Fell,
        "support of 0 N/m",
    );
    check(
        &region(
            "wall",
            [4.0, 0.0],
            [4.5, 10.0],
            "surface = \"obstacle\"\nheight_m = 1.0",
        ),
        0.4,
        OutcomeKind::Collided,
        "foot on an obstacle",
    );
    check(
        &region(
            "ramp",
            [4.0, 0.0],
            [12.0, 10.0],
            "surface = \"soil\"\nslope = { gradient = [0.9, 0.0] }",
        ),
        0.4,
        OutcomeKind::Fell,
        "slope",
    );
    check("", -0.2, OutcomeKind::Collided, "left the world");
    // Shallow water over hard ground is walkable: the robot crosses it and walks on to the edge.
    let (k, why, t) = walk(
        &region(
            "ford",
            [4.0, 0.0],
            [6.0, 10.0],
            "surface = \"water\"\ndepth_m = 0.1",
        ),
        0.4,
        60.0,
    );
    assert!(t > 40.0, "ended at {t} s");
    assert_eq!(k, OutcomeKind::Collided, "{why}");
    assert!(why.contains("left the world"), "{why}");
}

#[test]
fn a_low_obstacle_between_the_feet_is_no_collision_but_a_tall_one_is() {
    // 4 cm wide walls across the path: the feet step over a 0.1 m one; a 0.5 m one hits the body.
    let low = region(
        "sill",
        [4.6, 0.0],
        [4.64, 10.0],
        "surface = \"obstacle\"\nheight_m = 0.1",
    );
    let mut sim = no_camera(scenario(&low));
    sim.hardware().command_velocity(VelocityCommand {
        forward_mps: 0.4,
        yaw_rate_radps: 0.0,
    });
    // Stop while the sill lies between the front and rear feet.
    sim.step((4.62 - 2.0) / 0.4);
    assert!(
        sim.outcome().is_none() || sim.outcome().unwrap().reason.contains("foot"),
        "{:?}",
        sim.outcome()
    );
    let tall = region(
        "bar",
        [4.6, 0.0],
        [4.64, 10.0],
        "surface = \"obstacle\"\nheight_m = 0.5",
    );
    let (k, why, _) = walk(&tall, 0.4, 30.0);
    assert_eq!(k, OutcomeKind::Collided);
    assert!(why.contains("obstacle"), "{why}");
}

#[test]
fn goal_timeout_and_no_path() {
    let mut sim = no_camera(Scenario::from_toml_str(
        "name = \"g\"\nsize_m = [10.0, 10.0]\n[robot]\nstart_m = [2.0, 5.0]\ngoal_m = [4.0, 5.0]\n",
        Path::new("g.toml"),
        Path::new("."),
    )
    .unwrap());
    sim.hardware().command_velocity(VelocityCommand {
        forward_mps: 1.0,
        yaw_rate_radps: 0.0,
    });
    let mut outcome = None;
    for _ in 0..100 {
        if let Some(o) = sim.step(0.1) {
            outcome = Some(o.clone());
            break;
        }
    }
    let o = outcome.unwrap();
    assert_eq!(o.kind, OutcomeKind::ReachedGoal);
    // Clamped to 0.4 m/s: 1.7 m to the goal's tolerance takes 4.25 s.
    assert!((o.time_s - 4.25).abs() < 0.02, "{}", o.time_s);
    let truth = sim.ground_truth();
    assert!((truth.distance_walked_m() - 1.7).abs() < 0.01);

    let mut s = scenario("");
    s.time_limit_s = 1.0;
    let mut sim = no_camera(s);
    assert_eq!(sim.step(5.0).map(|o| o.kind), Some(OutcomeKind::Timeout));
    assert!((sim.time_s() - 1.0).abs() < 1e-9);

    let mut sim = no_camera(scenario(""));
    sim.hardware().command_velocity(VelocityCommand {
        forward_mps: 0.2,
        yaw_rate_radps: 0.0,
    });
    sim.report_no_path();
    assert!(
        sim.step(0.5).is_none(),
        "no_path waits until the robot stops"
    );
    sim.hardware().command_velocity(VelocityCommand::STOP);
    assert_eq!(sim.step(0.1).map(|o| o.kind), Some(OutcomeKind::NoPath));
}

#[test]
fn same_seed_same_frames_bit_for_bit_other_seed_other_noise() {
    let frames = |seed: Option<u64>| {
        let mut sim = Simulator::new(
            scenario(&format!("[ground]\nroughness_m = 0.02\n{SMALL_CAMERA}")),
            seed,
        );
        sim.hardware().command_velocity(VelocityCommand {
            forward_mps: 0.3,
            yaw_rate_radps: 0.2,
        });
        let mut out = Vec::new();
        for _ in 0..2 {
            sim.step(1.0 / 6.0);
            out.push(sim.hardware().poll_frame().unwrap());
        }
        out
    };
    let bits = |f: &hardware::RgbdFrame| {
        (
            f.depth_m.iter().map(|d| d.to_bits()).collect::<Vec<_>>(),
            f.rgb.clone(),
            f.seq,
            f.stamp_s,
        )
    };
    let (a, b, c) = (frames(None), frames(None), frames(Some(99)));
    assert_eq!(
        a.iter().map(bits).collect::<Vec<_>>(),
        b.iter().map(bits).collect::<Vec<_>>()
    );
    assert_eq!(a[1].seq, 2);
    assert_ne!(a[0].rgb, c[0].rgb);
    assert_ne!(bits(&a[0]).0, bits(&c[0]).0);
}

#[test]
fn odometry_and_feet_follow_the_commands() {
    let mut sim = no_camera(scenario(""));
    let hw = sim.hardware();
    hw.command_velocity(VelocityCommand {
        forward_mps: 0.4,
        yaw_rate_radps: 0.4,
    });
    sim.step(2.0);
    let odo = sim.hardware().odometry();
    assert!((odo.heading_rad - 0.8).abs() < 1e-9);
    assert!((odo.forward_speed_mps - 0.4).abs() < 1e-12);
    // On flat ground: the body 0.4 m above the feet, the feet at the footprint's corners.
    assert!((odo.z_m - 0.4).abs() < 1e-12);
    let feet = sim.hardware().feet_in_world();
    let fl = feet[0];
    let body = [odo.x_m, odo.y_m];
    let (c, s) = (odo.heading_rad.cos(), odo.heading_rad.sin());
    let expected = [
        body[0] + 0.325 * c - 0.155 * s,
        body[1] + 0.325 * s + 0.155 * c,
    ];
    assert!((fl[0] - expected[0]).abs() < 1e-9 && (fl[1] - expected[1]).abs() < 1e-9);
    let truth = sim.ground_truth();
    assert!(
        (truth.base().x_m - odo.x_m).abs() < 1e-12,
        "no drift by default"
    );
}

#[test]
fn odometry_drifts_when_asked() {
    let mut sim = no_camera(scenario(
        "[sensors.odometry]\nscale_error_std = 0.05\nheading_drift_rad_per_sqrt_m = 0.02\n",
    ));
    sim.hardware().command_velocity(VelocityCommand {
        forward_mps: 0.4,
        yaw_rate_radps: 0.0,
    });
    sim.step(10.0);
    let odo = sim.hardware().odometry();
    let truth = sim.ground_truth();
    let err = (truth.base().x_m - odo.x_m).hypot(truth.base().y_m - odo.y_m);
    assert!(err > 1e-4 && err < 1.0, "drift {err}");
}

#[test]
fn oracle_marks_water_soft_soil_and_obstacles_untraversable() {
    let extra = format!(
        "{}{}{}",
        region(
            "pond",
            [6.0, 0.0],
            [8.0, 10.0],
            "surface = \"water\"\ndepth_m = 0.5"
        ),
        region(
            "ford",
            [10.0, 0.0],
            [12.0, 10.0],
            "surface = \"water\"\ndepth_m = 0.1"
        ),
        region(
            "rock",
            [14.0, 4.0],
            [15.0, 6.0],
            "surface = \"obstacle\"\nheight_m = 1"
        )
    );
    let sim = no_camera(scenario(&extra));
    let (w, h, grid) = sim.ground_truth().oracle_traversability(0.25);
    assert_eq!((w, h), (80, 40));
    let at = |x: f64, y: f64| grid[(y / 0.25) as usize * w + (x / 0.25) as usize];
    assert_eq!(at(3.0, 5.0), 1.0);
    assert_eq!(at(7.0, 5.0), 0.0);
    assert_eq!(at(11.0, 5.0), 1.0);
    assert_eq!(at(14.5, 5.0), 0.0);
    assert_eq!(at(0.05, 5.0), 0.0, "the world's edge");
}

#[test]
fn rough_rock_is_walkable_and_a_slope_is_measured_on_the_ground_not_the_feet() {
    // The seed paper's rocky area: rough (0.09 m) but not steep; the robot walks across it.
    let rocks = region(
        "rocks",
        [3.0, 0.0],
        [8.0, 10.0],
        "surface = \"rock\"\nroughness_m = 0.09",
    );
    let (k, why, t) = walk(&rocks, 0.4, 60.0);
    assert_eq!(k, OutcomeKind::Collided, "{why}");
    assert!(why.contains("left the world") && t > 40.0, "{why} at {t} s");
    // A 28-degree ramp is climbable, a 32-degree one is not. The ramps run to the world's edge
    // (a ramp that ends in mid-field ends in a cliff).
    let ramp = |g: f64| {
        region(
            "ramp",
            [4.0, 0.0],
            [20.0, 10.0],
            &format!("surface = \"soil\"\nslope = {{ gradient = [{g}, 0.0] }}"),
        )
    };
    let (k, why, t) = walk(&ramp(28f64.to_radians().tan()), 0.4, 60.0);
    assert!(why.contains("left the world"), "{k:?} {why} at {t} s");
    let (k, why, _) = walk(&ramp(32f64.to_radians().tan()), 0.4, 60.0);
    assert_eq!(k, OutcomeKind::Fell, "{why}");
    // It falls as soon as the fit over the footprint passes 30 degrees, on the way onto the ramp.
    assert!(why.contains("body on a slope of 30."), "{why}");
}

#[test]
fn a_frame_read_late_finds_the_odometry_of_its_capture() {
    // The robot walks onto a 0.1 m step up; frames fall due between the agent's reads, and the
    // body pitches while it climbs: the odometry at the frame's stamp is the pose it was taken
    // from, not the newest.
    let step = region(
        "step",
        [2.6, 0.0],
        [20.0, 10.0],
        "surface = \"soil\"\nheight_m = 0.1",
    );
    let mut sim = Simulator::new(scenario(&format!("{SMALL_CAMERA}{step}")), None);
    let mut late = 0;
    for _ in 0..60 {
        sim.hardware().command_velocity(VelocityCommand {
            forward_mps: 0.4,
            yaw_rate_radps: 0.0,
        });
        assert!(sim.step_for(hardware::Nanos::from_millis(50)).is_none());
        let hw = sim.hardware();
        let now = hw.odometry();
        if let Some(frame) = hw.poll_frame() {
            let at = hw
                .odometry_at(frame.stamp_s)
                .expect("the capture's odometry is kept");
            assert_eq!(at.stamp_s, frame.stamp_s);
            if at.stamp_s < now.stamp_s {
                late += 1;
                assert!(at.x_m < now.x_m, "{at:?} {now:?}");
            }
        }
        // A stamp older than the history holds, or later than the newest tick, has no odometry.
        assert!(hw.odometry_at(now.stamp_s - 5.0).is_none());
        assert!(hw.odometry_at(now.stamp_s + 0.007).is_none());
    }
    assert!(late > 0, "no frame fell due between two reads");
}
