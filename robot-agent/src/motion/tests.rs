//! The motion layer on small maps drawn as pictures, and the shield's property on random ones.

use hardware::{ArmGeometry, BaseLimits, Body, Pose2, VelocityCommand};
use proptest::prelude::*;
use terrain::grid_map::{Index, Position};

use super::constraints::tests::from_ascii;
use super::constraints::{ConstraintMap, reason};
use super::field::CostField;
use super::local_planner::{LocalPlanner, LocalPlannerConfig, Target};
use super::shield::{FootTrail, Shield, ShieldConfig};
use super::*;

fn body() -> Body {
    Body::new(BaseLimits::default(), ArmGeometry::default())
}

/// A map drawn in blocks of 0.1 m (2 x 2 cells of 5 cm), top row first: `#` impassable, `?`
/// unprobed, `.` free, ` ` unknown. The lower-left corner is at (0, 0).
fn blocks(picture: &str) -> ConstraintMap {
    let lines: Vec<&str> = picture
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.trim_start().trim_start_matches('|'))
        .collect();
    let width = lines.iter().map(|l| l.len()).max().unwrap_or(0);
    let mut fine = String::new();
    for line in lines {
        let padded = format!("{line:.<width$}");
        let doubled: String = padded.chars().flat_map(|c| [c, c]).collect();
        fine.push_str(&doubled);
        fine.push('\n');
        fine.push_str(&doubled);
        fine.push('\n');
    }
    from_ascii(&fine, 0.05, Position::new(0.0, 0.0))
}

/// Whether the body's box (grown by `grow_m`) at `pose` overlaps a hard cell, checked cell by
/// cell over the whole map: the oracle the fast paths are tested against.
fn touches(map: &ConstraintMap, pose: Pose2, grow_m: f64) -> bool {
    let b = body().box_at(pose, grow_m);
    let g = *map.geometry();
    if !map.on_map(&b) {
        return true;
    }
    (0..g.height).any(|y| {
        (0..g.width).any(|x| {
            let i = Index::new(x, y);
            let p = g.position_of(i);
            map.flags(i) != 0 && b.overlaps_square([p.x, p.y], g.resolution_m)
        })
    })
}

/// Guidance along a straight path from `a` to `b`, with the level `horizon_m` along.
fn guidance(map: &ConstraintMap, a: [f64; 2], b: [f64; 2]) -> (CostField, Vec<PathSample>) {
    let samples = sample_path(&[a, b], a, 0.05);
    let mut seeds = Vec::new();
    guidance_seeds(map, &samples, &mut seeds);
    let mut field = CostField::default();
    field.build(map, &seeds, body().inscribed_radius_m() - 0.05);
    (field, samples)
}

/// Runs `plan`'s commands through `driver` in a perfect kinematic loop, checking every pose with
/// the oracle; returns the final pose.
fn execute(driver: &mut Driver, map: &ConstraintMap, start: Pose2, seconds: f64) -> Pose2 {
    let dt = 0.05;
    let mut pose = start;
    for _ in 0..(seconds / dt) as usize {
        let cmd = driver.command(pose, map, dt);
        for k in 1..=10 {
            let p = pose.advance(cmd, dt * f64::from(k) / 10.0);
            assert!(
                !touches(map, p, 0.0),
                "the robot touched a hard cell at {p:?} (command {cmd:?})"
            );
        }
        pose = pose.advance(cmd, dt);
    }
    pose
}

fn driver() -> Driver {
    Driver::new(
        body(),
        DriverConfig::default(),
        LocalPlannerConfig::default(),
        ShieldConfig::default(),
    )
}

#[test]
fn a_passage_narrower_than_the_body_has_no_plan_through_it() {
    // A wall at x = 2.0 .. 2.2 m with a 0.3 m gap; the body is 0.31 m wide.
    let map = blocks(
        "
|....................##..................
|....................##..................
|....................##..................
|....................##..................
|....................##..................
|....................##..................
|....................##..................
|....................##..................
|........................................
|........................................
|........................................
|....................##..................
|....................##..................
|....................##..................
|....................##..................
|....................##..................
|....................##..................
|....................##..................
|....................##..................
|....................##..................
",
    );
    let (field, _) = guidance(&map, [0.6, 1.0], [3.6, 1.0]);
    // The field's disc is smaller than the body: it passes the gap (it is only a heuristic).
    assert!(field.at(3.0, 1.0).is_finite());
    let mut planner = LocalPlanner::new(LocalPlannerConfig::default());
    let start = Pose2::new(0.6, 1.0, 0.0);
    let plan = planner.plan(
        &map,
        &body(),
        start,
        &field,
        &Target::Near {
            point: [3.4, 1.0],
            radius_m: 0.2,
        },
        None,
    );
    if let Some(plan) = plan {
        assert!(!plan.complete, "{plan:?}");
        assert!(
            plan.end.x_m < 2.0,
            "the plan went through the gap: {plan:?}"
        );
    }
}

#[test]
fn a_dead_end_is_backed_out_of_and_the_robot_turns_once_clear() {
    // A pocket 0.6 m wide, open to the west; the robot stands in it facing east, and the way
    // on lies to the west. It is too narrow to turn in.
    let map = blocks(
        "
|..........................................
|..........................................
|..........................................
|..........................................
|..........................................
|.......................#########..........
|...............................#..........
|...............................#..........
|...............................#..........
|...............................#..........
|...............................#..........
|...............................#..........
|.......................#########..........
|..........................................
|..........................................
|..........................................
|..........................................
|..........................................
",
    );
    let start = Pose2::new(2.7, 0.9, 0.0);
    assert!(!touches(&map, start, 0.03));
    assert!(touches(&map, Pose2::new(2.7, 0.9, 1.5), 0.0));
    let (field, _) = guidance(&map, [2.7, 0.9], [0.3, 0.9]);
    let mut d = driver();
    let planned = d.replan(
        &map,
        &field,
        start,
        Aim::Guidance {
            level: 0.3,
            goal: Some(([0.5, 0.9], 0.2)),
        },
    );
    assert!(matches!(planned, Planned::Complete { .. }), "{planned:?}");
    let plan = d.plan().expect("a plan").clone();
    // It cannot turn in the pocket: the first motion is backward.
    assert!(
        plan.segments[0].cmd.forward_mps < 0.0,
        "{:?}",
        plan.segments
    );
    let end = execute(&mut d, &map, start, plan.duration_s() + 1.0);
    assert!((end.x_m - 0.5).hypot(end.y_m - 0.9) <= 0.25, "{end:?}");
}

#[test]
fn a_probe_pose_beside_a_patch_is_reached_without_touching_it() {
    // An unprobed patch north-east of the robot; the spot lies 0.15 m inside its south edge.
    let map = blocks(
        "
|..............................
|..................??????......
|..................??????......
|..................??????......
|..................??????......
|..................??????......
|..................??????......
|..............................
|..............................
|..............................
|..............................
|..............................
|..............................
|..............................
",
    );
    let spot = [2.1, 0.85];
    assert_ne!(map.flags_at(spot[0], spot[1]) & reason::UNPROBED, 0);
    let b = body();
    let mut seeds = Vec::new();
    probe_seeds(&map, &b, spot, 0.1, &mut seeds);
    let mut field = CostField::default();
    field.build(&map, &seeds, b.inscribed_radius_m() - 0.05);
    let start = Pose2::new(0.5, 0.5, 0.0);
    let mut d = driver();
    let planned = d.replan(&map, &field, start, Aim::Probe { spot });
    assert!(matches!(planned, Planned::Complete { .. }), "{planned:?}");
    let plan = d.plan().expect("plan").clone();
    let end = execute(&mut d, &map, start, plan.duration_s() + 0.5);
    assert!(b.arm_reaches(end, spot, 0.0, 0.0), "{end:?}");
}

#[test]
fn beside_brush_just_probed_soft_the_robot_does_not_step_in_while_the_path_leaves_diagonally() {
    // The big-field fall: the robot stopped at the brush's border to probe it (its nose 0.1 m
    // from the patch), the probe read soft, and the base's path now leaves diagonally past the
    // patch's corner. A turn here would swing the front corner onto the brush.
    let map = blocks(
        "
|...........................########
|...........................########
|...........................########
|...........................########
|...........................########
|...........................########
|...........................########
|...........................########
|...........................########
|...........................########
|.............................######
|....................................
|....................................
|....................................
|....................................
|....................................
|....................................
|....................................
|....................................
|....................................
",
    );
    // The nose 3 cm from the brush: nearer than the planner itself would stand.
    let start = Pose2::new(2.7 - 0.325 - 0.03, 1.5, 0.0);
    assert!(!touches(&map, start, 0.0));
    // The turn toward the path: refused by the shield.
    let mut shield = Shield::new(ShieldConfig::default());
    let turn = VelocityCommand {
        forward_mps: 0.0,
        yaw_rate_radps: -0.8,
    };
    assert!(shield.check(turn, start, &body(), &map, None).is_err());
    // The planned way out reaches the path beyond the corner and never touches the brush.
    let goal = [3.2, 0.45];
    let (field, _) = guidance(&map, [start.x_m, start.y_m], goal);
    let mut d = driver();
    let planned = d.replan(
        &map,
        &field,
        start,
        Aim::Guidance {
            level: 0.1,
            goal: Some((goal, 0.2)),
        },
    );
    assert!(
        matches!(planned, Planned::Complete { .. }),
        "{planned:?} {:?} field at start {} at goal {}",
        d.plan(),
        field.at(start.x_m, start.y_m),
        field.at(goal[0], goal[1])
    );
    let duration = d.plan().expect("plan").duration_s();
    let end = execute(&mut d, &map, start, duration + 1.0);
    assert!(
        (end.x_m - goal[0]).hypot(end.y_m - goal[1]) <= 0.25,
        "{end:?}"
    );
}

#[test]
fn a_robot_whose_map_changed_under_it_may_move_off_the_bad_ground_but_not_onto_more() {
    // Impassable cells appeared under the robot's rear (a smeared border); ahead is clear.
    let map = blocks(
        "
|..............................
|..............................
|..............................
|####..........................
|####..........................
|####..........................
|####..........................
|..............................
|..............................
|..............................
",
    );
    let start = Pose2::new(0.62, 0.5, 0.0);
    assert!(touches(&map, start, 0.0));
    let mut shield = Shield::new(ShieldConfig::default());
    let cmd = |forward_mps, yaw_rate_radps| VelocityCommand {
        forward_mps,
        yaw_rate_radps,
    };
    // Without a trail of where the feet stood, no motion is allowed: the rear feet would slide
    // over cells the map calls bad.
    assert!(
        shield
            .check(cmd(0.2, 0.0), start, &body(), &map, None)
            .is_err()
    );
    // The robot walked in from the west: its feet stood on every cell along their lines. Ahead
    // (off the bad ground, the rear feet where the front feet were) is allowed; back (over more
    // of it) and turning (the rear feet sideways onto bad cells no foot stood on) are not.
    let mut trail = FootTrail::new(0.05, 10_000);
    for k in 0..=102 {
        trail.record(body().feet_at(Pose2::new(-0.4 + 0.01 * f64::from(k), 0.5, 0.0)));
    }
    assert!(
        shield
            .check(cmd(0.2, 0.0), start, &body(), &map, Some(&trail))
            .is_ok()
    );
    assert!(
        shield
            .check(cmd(-0.2, 0.0), start, &body(), &map, Some(&trail))
            .is_err()
    );
    assert!(
        shield
            .check(cmd(0.0, 0.8), start, &body(), &map, Some(&trail))
            .is_err()
    );
}

#[test]
fn a_robot_beside_a_cell_that_turned_hard_may_slide_along_it_or_away_but_not_nearer() {
    // A probe found deep water beside the robot: cells 1.5 cm off its right side, alongside
    // its front, turned hard under it (ditch-ford seed 2: every motion, back too, was
    // refused, and the robot stood in the ford until the time ran out).
    let map = super::constraints::tests::free_map(60, 40, |x, y| y == 16 && (22..26).contains(&x));
    let b = body();
    let start = Pose2::new(1.0, 0.85 + b.half_width_m() + 0.015, 0.0);
    assert!(!touches(&map, start, 0.0) && touches(&map, start, 0.0175));
    let planner = LocalPlannerConfig::default();
    let sweep = planner.sweep();
    let shield_config = ShieldConfig::default();
    let allowance = shield::Allowance::for_planner(sweep, shield_config.step_m);
    let cmd = |forward_mps, yaw_rate_radps| VelocityCommand {
        forward_mps,
        yaw_rate_radps,
    };
    let allowed = |c: VelocityCommand| {
        let mut motion = shield::Motion::allowing(&map, &b, start, sweep, allowance, None);
        let mut poses = Vec::new();
        sweep.poses(&b, start, c, 0.25, &mut poses);
        poses.iter().all(|p| motion.allowed(&map, &b, *p).is_ok())
    };
    // Along it (ahead or back), and turning away from it, the body comes no nearer.
    assert!(allowed(cmd(0.2, 0.0)));
    assert!(allowed(cmd(-0.2, 0.0)));
    assert!(allowed(cmd(0.0, 0.4)));
    // Turning toward it brings the front-right corner nearer: refused.
    assert!(!allowed(cmd(0.0, -0.4)));
    assert!(!allowed(cmd(0.2, -0.8)));
    // The shield behind the planner passes what the planner allows, and stops the rest.
    let mut shield = Shield::behind_planner(shield_config, sweep);
    assert!(shield.check(cmd(-0.2, 0.0), start, &b, &map, None).is_ok());
    assert!(shield.check(cmd(0.0, -0.4), start, &b, &map, None).is_err());
    // What the shield lets through never touches the hard cells.
    for c in [cmd(0.2, 0.0), cmd(-0.2, 0.0), cmd(0.0, 0.4)] {
        let h = shield.config().horizon_s;
        for k in 1..=100 {
            let p = start.advance(c, h * f64::from(k) / 100.0);
            assert!(!touches(&map, p, 0.0), "{c:?} touches at {p:?}");
        }
    }
}

/// A random map of 3 x 3 m: a few rectangles and discs of hard cells of random kinds.
fn random_map(blobs: &[(u8, f64, f64, f64)]) -> ConstraintMap {
    random_map_of(blobs, b"#? ")
}

/// [`random_map`] with the blobs' kinds drawn from `kinds` (as `from_ascii` reads them).
fn random_map_of(blobs: &[(u8, f64, f64, f64)], kinds: &[u8]) -> ConstraintMap {
    let (w, h) = (60usize, 60usize);
    let mut text = String::new();
    for row in 0..h {
        let y = h - 1 - row;
        for x in 0..w {
            let p = [(x as f64 + 0.5) * 0.05, (y as f64 + 0.5) * 0.05];
            let c = blobs
                .iter()
                .find(|(_, cx, cy, r)| (p[0] - cx).hypot(p[1] - cy) <= *r)
                .map_or('.', |(k, ..)| {
                    char::from(kinds[usize::from(*k) % kinds.len()])
                });
            text.push(c);
        }
        text.push('\n');
    }
    from_ascii(&text, 0.05, Position::new(0.0, 0.0))
}

/// The oracle of the shield's properties: if the default shield passes `cmd` from `start`, the
/// first pose within its horizon, tested every `step_m` of motion, at which the body touches a
/// hard cell.
fn passed_and_touched(
    map: &ConstraintMap,
    b: &Body,
    start: Pose2,
    cmd: VelocityCommand,
    step_m: f64,
) -> Option<Pose2> {
    let mut shield = Shield::new(ShieldConfig::default());
    shield.check(cmd, start, b, map, None).ok()?;
    let cmd = b.clamp(cmd);
    let h = shield.config().horizon_s;
    let speed = cmd.forward_mps.abs() + cmd.yaw_rate_radps.abs() * b.circumscribed_radius_m();
    let n = ((speed * h / step_m).ceil() as usize).max(1);
    (1..=n)
        .map(|k| start.advance(cmd, h * k as f64 / n as f64))
        .find(|p| touches(map, *p, 0.0))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    /// No command that the shield passes sweeps the body over a hard cell within its horizon,
    /// checked by an oracle that tests every cell at every 2 mm of motion.
    #[test]
    fn no_command_that_passes_the_shield_touches_a_hard_cell(
        blobs in proptest::collection::vec((0u8..3, 0.0f64..3.0, 0.0f64..3.0, 0.05f64..0.4), 1..6),
        x in 0.5f64..2.5,
        y in 0.5f64..2.5,
        heading in -3.2f64..3.2,
        forward in -0.3f64..0.5,
        yaw in -1.0f64..1.0,
    ) {
        let map = random_map(&blobs);
        let b = body();
        let start = Pose2::new(x, y, heading);
        prop_assume!(!touches(&map, start, 0.0));
        let cmd = VelocityCommand { forward_mps: forward, yaw_rate_radps: yaw };
        let touched = passed_and_touched(&map, &b, start, cmd, 0.002);
        prop_assert!(touched.is_none(), "passed {cmd:?} from {start:?} touches at {touched:?}");
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    /// The same beside a hard patch, the robot's side or end a few millimetres to 5 cm from
    /// it (where the shield lets the body slide along, or turn away from, cells it stands
    /// near, no nearer): still nothing that passes touches a hard cell.
    #[test]
    fn nothing_that_passes_the_shield_beside_hard_ground_touches_it(
        r in 0.1f64..0.5,
        bearing in -3.2f64..3.2,
        heading in -3.2f64..3.2,
        gap in 0.0f64..0.05,
        forward in -0.3f64..0.5,
        yaw in -1.0f64..1.0,
    ) {
        let map = random_map(&[(0, 1.5, 1.5, r)]);
        let b = body();
        // The body's outline `gap` beyond the disc's rim, along the bearing from its centre.
        let (sb, cb) = bearing.sin_cos();
        let probe = |d: f64| Pose2::new(1.5 + d * cb, 1.5 + d * sb, heading);
        let mut d = r;
        while touches(&map, probe(d), gap) && d < 1.4 {
            d += 0.002;
        }
        let start = probe(d);
        prop_assume!(!touches(&map, start, 0.0));
        let cmd = VelocityCommand { forward_mps: forward, yaw_rate_radps: yaw };
        let touched = passed_and_touched(&map, &b, start, cmd, 0.0005);
        prop_assert!(touched.is_none(), "passed {cmd:?} from {start:?} touches at {touched:?}");
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(600))]

    /// What the local planner's rule allows from a start, the shield behind it passes from that
    /// start, on maps with hard cells and ground no foot may stand on: a plan the follower
    /// refuses would leave the robot replanning the same plan for ever (it did, beside the
    /// margin of unprobed water, where the planner's wider box counted cells near the start that
    /// the shield's narrower one did not; and on a hillside, where the planner's coarser poses
    /// stepped a foot over a corner of ground no probe spoke for that the shield's caught).
    #[test]
    fn the_shield_passes_what_the_planner_allows_from_the_same_start(
        blobs in proptest::collection::vec((0u8..4, 0.0f64..3.0, 0.0f64..3.0, 0.05f64..0.4), 1..6),
        x in 0.5f64..2.5,
        y in 0.5f64..2.5,
        heading in -3.2f64..3.2,
        forward in prop::sample::select(vec![-0.2, 0.0, 0.2, 0.4]),
        yaw in prop::sample::select(vec![-0.8, -0.4, 0.0, 0.4, 0.8]),
    ) {
        let map = random_map_of(&blobs, b"#? f");
        let b = body();
        let start = Pose2::new(x, y, heading);
        prop_assume!(!map.box_touches_hard(&b.box_at(start, 0.0)));
        let cmd = VelocityCommand { forward_mps: forward, yaw_rate_radps: yaw };
        prop_assume!(cmd != VelocityCommand::STOP);
        let planner = LocalPlannerConfig::default();
        let sweep = planner.sweep();
        let shield_config = ShieldConfig::default();
        let allowance = shield::Allowance::for_planner(sweep, shield_config.step_m);
        let mut motion = shield::Motion::allowing(&map, &b, start, sweep, allowance, None);
        let mut poses = Vec::new();
        sweep.poses(&b, start, cmd, planner.primitive_s, &mut poses);
        prop_assume!(poses.iter().all(|p| motion.allowed(&map, &b, *p).is_ok()));
        let mut shield = Shield::behind_planner(shield_config, sweep);
        let checked = shield.check(cmd, start, &b, &map, None);
        prop_assert!(checked.is_ok(), "the planner allows {cmd:?} from {start:?}; the shield: {checked:?}");
    }
}

#[test]
fn plans_keep_turning_room_beside_a_bank_where_they_can() {
    // A bank of hard ground along the east (x >= 2.0 m); the robot stands 0.3 m from it,
    // facing north, and the way leads 3.4 m north along it. A legged base cannot step
    // sideways: walked parallel to the bank within its turning circle, it can only go on or
    // back (ditch-ford seed 7, rates 1.2x: pinned so, it stood by the water until the time ran
    // out). The plan steps out to turning room and back in near the end, where the aim lies.
    let row = format!("|{}{}\n", ".".repeat(20), "#".repeat(4));
    let map = blocks(&row.repeat(44));
    let start = Pose2::new(1.7, 0.5, std::f64::consts::FRAC_PI_2);
    let goal = [1.7, 3.9];
    let (field, _) = guidance(&map, [1.7, 0.5], goal);
    let b = body();
    let config = LocalPlannerConfig::default();
    let turn_room = LocalPlanner::new(config.clone()).turn_room_m(&map, &b);
    // How far the plan walks with hard ground within its turning circle.
    let pinned_m = |pinned_factor: f64| {
        let mut planner = LocalPlanner::new(LocalPlannerConfig {
            pinned_factor,
            ..config.clone()
        });
        let plan = planner
            .plan(
                &map,
                &b,
                start,
                &field,
                &Target::Near {
                    point: goal,
                    radius_m: 0.15,
                },
                None,
            )
            .expect("a plan");
        assert!(plan.complete, "{plan:?}");
        let (mut length, mut last) = (0.0, start);
        let steps = (plan.duration_s() / 0.05).ceil() as usize;
        for k in 1..=steps {
            let p = plan.pose_at(k as f64 * 0.05);
            if map.clearance_at(p.x_m, p.y_m) < turn_room {
                length += p.distance_to(last);
            }
            last = p;
        }
        length
    };
    let kept = pinned_m(1.0);
    let careless = pinned_m(0.0);
    assert!(
        kept < careless / 2.0 && careless > 3.0,
        "walked {kept:.2} m without turning room (without the cost: {careless:.2} m)"
    );
}
