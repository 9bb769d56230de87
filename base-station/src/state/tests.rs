//! Unit tests of the core: registration against the closed form, the planner in the loop,
//! probe policies, overrides, presence and refused maps. Plain calls, no network.

use std::time::{Duration, Instant};

use protocol::{DecidedBy, Plan, ProbeId, RobotId, Verdict};
use terrain::grid_map::{Index, Position};

use terrain::semantics::WATER;

use super::*;
use crate::config::{BaseConfig, PolicyMode};
use crate::fixtures::{local_map, pose, probe_request, probe_result};

const R: f64 = 0.05;

/// A 10 x 10 m global map from (0, 0), small enough for debug-build tests.
fn station(mode: PolicyMode) -> Station {
    let mut config = BaseConfig::default();
    config.map.origin_m = [0.0, 0.0];
    config.map.size_m = [10.0, 10.0];
    config.map.planning_margin_m = 1.0;
    config.mission.approval = mode;
    config.mission.timeout_s = 5.0;
    Station::new(config).unwrap()
}

fn id(name: &str) -> RobotId {
    RobotId::new(name).unwrap()
}

/// An 8 x 8 m traversability map from (1, 1) with `t(x, y)` per cell and a fixed variance.
fn t_map(seq: u64, stamp_s: f64, t: impl Fn(f64, f64) -> f32) -> protocol::LocalMap {
    local_map(
        seq,
        stamp_s,
        R,
        [1.0, 1.0],
        [160, 160],
        &["traversability", "traversability_variance"],
        |layer, x, y| {
            if layer == "traversability" {
                t(x, y)
            } else {
                0.01
            }
        },
    )
}

fn paths(out: &Outputs) -> Vec<&PathUpdate> {
    out.to_robots
        .iter()
        .filter_map(|(_, m)| match m {
            ToRobot::Path(p) => Some(p),
            _ => None,
        })
        .collect()
}

fn decisions(out: &Outputs) -> Vec<&ProbeDecision> {
    out.to_robots
        .iter()
        .filter_map(|(_, m)| match m {
            ToRobot::Decision(d) => Some(d),
            _ => None,
        })
        .collect()
}

/// A robot at (2, 5) with a goal at (8, 5), and the whole local map free.
fn walking(s: &mut Station, now: Instant) -> RobotId {
    let a = id("alpha");
    s.on_presence(&a, true, now);
    s.on_pose(&a, pose(1, 1.0, 2.0, 5.0), now);
    s.set_goal(&a, 8.0, 5.0, 0.3).unwrap();
    a
}

#[test]
fn registration_of_streamed_maps_matches_the_closed_form() {
    let mut s = station(PolicyMode::Auto);
    let now = Instant::now();
    let a = id("alpha");
    // Three maps with values z_k and variances v_k over the same cells; the fused value is the
    // inverse-variance weighted mean, its variance the harmonic combination.
    let zs = [(0.9_f32, 0.02_f32), (0.5, 0.01), (0.7, 0.04)];
    for (k, &(z, v)) in zs.iter().enumerate() {
        let map = local_map(
            k as u64,
            k as f64,
            R,
            [2.0, 3.0],
            [40, 20],
            &["traversability", "traversability_variance", WATER, "step"],
            |layer, _, _| match layer {
                "traversability" => z,
                "traversability_variance" => v,
                _ => 0.25 * k as f32,
            },
        );
        s.on_local_map(&a, map, now);
    }
    let w: f64 = zs.iter().map(|&(_, v)| 1.0 / f64::from(v)).sum();
    let mu: f64 = zs
        .iter()
        .map(|&(z, v)| f64::from(z) / f64::from(v))
        .sum::<f64>()
        / w;
    let grid = s.map().grid();
    let cell = s.map().index_of(Position::new(2.5, 3.5)).unwrap();
    let fused = f64::from(grid.at("traversability", cell).unwrap());
    let var = f64::from(grid.at("traversability_variance", cell).unwrap());
    assert!((fused - mu).abs() < 1e-5, "{fused} vs {mu}");
    assert!((var - 1.0 / w).abs() < 1e-6, "{var} vs {}", 1.0 / w);
    // Constant-variance layer (water): equal weights, so the plain mean of 0, 0.25, 0.5.
    assert!((grid.at(WATER, cell).unwrap() - 0.25).abs() < 1e-6);
    // So is the height step (for the console: its verdict is in traversability already).
    assert!((grid.at("step", cell).unwrap() - 0.25).abs() < 1e-6);
    // The planning layer is the fused traversability where no probe or override spoke.
    assert_eq!(
        grid.at(crate::global_map::PLANNING, cell),
        grid.at("traversability", cell)
    );
    // Outside the local maps nothing is known.
    assert!(
        grid.at("traversability", Index::new(0, 0))
            .unwrap()
            .is_nan()
    );
    assert_eq!(s.robot(&a).unwrap().maps_registered, 3);
}

#[test]
fn every_map_is_answered_with_its_map_seq_and_a_wall_under_the_path_replans() {
    let mut s = station(PolicyMode::Auto);
    let now = Instant::now();
    let a = walking(&mut s, now);
    // The first map sees only x < 4.5; the straight path runs on through unknown ground.
    let out = s.on_local_map(
        &a,
        t_map(7, 1.1, |x, _| if x < 4.5 { 1.0 } else { f32::NAN }),
        now,
    );
    let p = paths(&out);
    assert_eq!(p.len(), 1);
    assert_eq!(p[0].map_seq, 7);
    let Plan::Planned {
        waypoints,
        length_m,
        ..
    } = &p[0].plan
    else {
        panic!("{:?}", p[0].plan)
    };
    assert!((length_m - 6.0).abs() < 0.2, "{length_m}");
    assert_eq!(waypoints.len(), 2, "a straight line: {waypoints:?}");
    assert_eq!(waypoints.last(), Some(&[8.0, 5.0]));
    let straight = waypoints.clone();
    let seq = p[0].seq;

    // The next map sees a wall across y in [3, 7] at x = 5, under the straight path: the new
    // plan goes round it.
    let wall = |x: f64, y: f64| {
        if (4.9..5.1).contains(&x) && (3.0..7.0).contains(&y) {
            0.0
        } else {
            1.0
        }
    };
    let out = s.on_local_map(&a, t_map(8, 1.2, wall), now);
    let p = paths(&out);
    assert_eq!((p.len(), p[0].map_seq), (1, 8));
    assert!(p[0].seq > seq);
    let Plan::Planned {
        waypoints,
        length_m,
        ..
    } = &p[0].plan
    else {
        panic!("{:?}", p[0].plan)
    };
    assert_ne!(waypoints, &straight);
    assert!(*length_m > 6.5, "{length_m}");

    // A wall across the whole map blocks the goal: no path, said to the robot, the console and
    // the log.
    // The wall cells come with a small variance, so that they outweigh the free ground fused
    // there before (registration is a Kalman filter, not an overwrite).
    let on_wall = |x: f64| (4.9..5.1).contains(&x);
    let full = local_map(
        9,
        1.3,
        R,
        [0.0, 0.0],
        [200, 200],
        &["traversability", "traversability_variance"],
        |layer, x, _| match (layer, on_wall(x)) {
            ("traversability", wall) => {
                if wall {
                    0.0
                } else {
                    1.0
                }
            }
            (_, wall) => {
                if wall {
                    1e-4
                } else {
                    0.01
                }
            }
        },
    );
    let out = s.on_local_map(&a, full, now);
    let p = paths(&out);
    assert_eq!(p[0].map_seq, 9);
    let Plan::NoPath { reason } = &p[0].plan else {
        panic!("{:?}", p[0].plan)
    };
    assert!(reason.contains("no traversable path"), "{reason}");
    let robot = s.robot(&a).unwrap();
    assert_eq!(robot.no_path.as_deref(), Some(reason.as_str()));
    assert!(robot.path.is_none());
    assert!(
        s.log()
            .any(|e| e.level == "error" && e.text.contains("no path"))
    );
    let snapshot = s.snapshot_json(now);
    assert_eq!(snapshot["robots"][0]["no_path"], serde_json::json!(reason));
}

#[test]
fn a_map_without_a_goal_is_answered_too() {
    let mut s = station(PolicyMode::Auto);
    let now = Instant::now();
    let a = id("alpha");
    let out = s.on_local_map(&a, t_map(3, 0.5, |_, _| 1.0), now);
    let p = paths(&out);
    assert_eq!(p.len(), 1);
    assert_eq!(p[0].map_seq, 3);
    assert!(matches!(p[0].plan, Plan::NoPath { .. }));
    // No goal is not an alarm.
    assert_eq!(s.robot(&a).unwrap().no_path, None);
}

#[test]
fn another_robots_map_replans_only_when_it_changes_under_the_path() {
    let mut s = station(PolicyMode::Auto);
    let now = Instant::now();
    let a = walking(&mut s, now);
    s.on_local_map(&a, t_map(1, 1.1, |_, _| 1.0), now);
    let b = id("bravo");
    s.on_presence(&b, true, now);
    // Bravo maps far from alpha's path (y < 2): alpha is not replanned.
    let away = local_map(
        1,
        1.0,
        R,
        [1.0, 0.0],
        [100, 30],
        &["traversability"],
        |_, _, _| 0.0,
    );
    let out = s.on_local_map(&b, away, now);
    assert!(
        out.to_robots.iter().all(|(r, _)| r == &b),
        "{:?}",
        out.to_robots
    );
    // Bravo sees an obstacle on alpha's path: alpha is replanned (map_seq stays alpha's).
    let under = local_map(
        2,
        1.1,
        R,
        [4.8, 4.0],
        [10, 40],
        &["traversability"],
        |_, _, _| 0.0,
    );
    let out = s.on_local_map(&b, under, now);
    let alpha_paths: Vec<_> = out
        .to_robots
        .iter()
        .filter(|(r, m)| r == &a && matches!(m, ToRobot::Path(_)))
        .collect();
    assert_eq!(alpha_paths.len(), 1);
    let ToRobot::Path(p) = &alpha_paths[0].1 else {
        unreachable!()
    };
    assert_eq!(p.map_seq, 1);
}

#[test]
fn refused_maps_change_nothing_and_are_counted() {
    let mut s = station(PolicyMode::Auto);
    let now = Instant::now();
    let a = walking(&mut s, now);
    let before = s.map().seq();
    let coarse = local_map(
        1,
        1.0,
        0.1,
        [1.0, 1.0],
        [10, 10],
        &["traversability"],
        |_, _, _| 0.0,
    );
    let off = local_map(
        2,
        1.0,
        R,
        [1.013, 1.0],
        [10, 10],
        &["traversability"],
        |_, _, _| 0.0,
    );
    let huge = local_map(
        3,
        1.0,
        R,
        [0.0, 0.0],
        [600, 600],
        &["traversability"],
        |_, _, _| 0.0,
    );
    let outside = local_map(
        4,
        1.0,
        R,
        [50.0, 50.0],
        [10, 10],
        &["traversability"],
        |_, _, _| 0.0,
    );
    for map in [coarse, off, huge, outside] {
        let out = s.on_local_map(&a, map, now);
        assert!(paths(&out).is_empty());
    }
    assert_eq!(s.map().seq(), before);
    assert_eq!(s.counters().maps_refused, 4);
    assert_eq!(s.robot(&a).unwrap().maps_refused, 4);
    assert!(
        s.log()
            .any(|e| e.text.contains("differs from the global map"))
    );
}

#[test]
fn auto_policy_approves_at_once() {
    let mut s = station(PolicyMode::Auto);
    let now = Instant::now();
    let a = id("alpha");
    let out = s.on_probe_request(&a, probe_request(1, 10, 2.0, [3.0, 3.0], [4.0, 4.0]), now);
    let d = decisions(&out);
    assert_eq!(d.len(), 1);
    assert!(d[0].approved);
    assert_eq!(d[0].decided_by, DecidedBy::Policy);
    // Approving it again: no longer pending.
    assert!(matches!(
        s.decide_probe(None, ProbeId(1), true),
        Err(MissionError::Conflict(_))
    ));
}

#[test]
fn ask_policy_waits_for_the_operator_and_denies_on_timeout() {
    let mut s = station(PolicyMode::Ask);
    let now = Instant::now();
    let a = id("alpha");
    for probe in 1..=3 {
        let out = s.on_probe_request(
            &a,
            probe_request(probe, probe, 10.0, [3.0, 3.0], [4.0, 4.0]),
            now,
        );
        assert!(decisions(&out).is_empty());
    }
    let out = s.decide_probe(None, ProbeId(1), true).unwrap();
    assert_eq!(decisions(&out)[0].decided_by, DecidedBy::Operator);
    assert!(decisions(&out)[0].approved);
    let out = s.decide_probe(Some(&a), ProbeId(2), false).unwrap();
    assert!(!decisions(&out)[0].approved);
    assert!(matches!(
        s.decide_probe(None, ProbeId(9), true),
        Err(MissionError::NotFound(_))
    ));
    assert!(matches!(
        s.decide_probe(Some(&id("bravo")), ProbeId(3), true),
        Err(MissionError::NotFound(_))
    ));
    // The robot's clock reaches the deadline (10 + 5 s): probe 3 is denied by timeout.
    let out = s.on_pose(&a, pose(1, 14.9, 0.0, 0.0), now);
    assert!(decisions(&out).is_empty());
    let out = s.on_pose(&a, pose(2, 15.0, 0.0, 0.0), now);
    let d = decisions(&out);
    assert_eq!(
        (d.len(), d[0].probe_id, d[0].approved, d[0].decided_by),
        (1, ProbeId(3), false, DecidedBy::Timeout)
    );
    let err = s.decide_probe(None, ProbeId(3), true).unwrap_err();
    assert!(err.to_string().contains("timed_out"), "{err}");
    // Switching to auto approves whatever waits.
    s.on_probe_request(&a, probe_request(4, 4, 16.0, [3.0, 3.0], [4.0, 4.0]), now);
    let out = s.set_policy(PolicyMode::Auto, None).unwrap();
    assert_eq!(decisions(&out)[0].probe_id, ProbeId(4));
    assert!(s.set_policy(PolicyMode::Ask, Some(-1.0)).is_err());
}

#[test]
fn an_override_wins_over_the_probe_and_later_registrations() {
    let mut s = station(PolicyMode::Auto);
    let now = Instant::now();
    let a = walking(&mut s, now);
    // The robot probes the region (4.5..5.5) x (0..10) and finds it collapsible; its maps say so.
    s.on_probe_request(&a, probe_request(1, 5, 1.0, [4.5, 0.0], [5.5, 10.0]), now);
    s.on_probe_result(&a, probe_result(1, 5, 1.5, [5.0, 5.0], 10.0), now);
    let in_region = |x: f64| (4.5..5.5).contains(&x);
    let soft = |seq, stamp| {
        local_map(
            seq,
            stamp,
            R,
            [0.0, 0.0],
            [200, 200],
            &["traversability", "collapsibility"],
            move |layer, x, _| match (layer, in_region(x)) {
                ("collapsibility", true) => 0.9,
                ("collapsibility", false) => f32::NAN,
                (_, true) => 0.0,
                _ => 1.0,
            },
        )
    };
    let out = s.on_local_map(&a, soft(1, 2.0), now);
    assert!(matches!(paths(&out)[0].plan, Plan::NoPath { .. }));
    // The operator knows better: traversable. The override is sent, logged with its time, and
    // the robot replanned.
    let out = s
        .override_probe(None, ProbeId(1), Verdict::Traversable, "ops")
        .unwrap();
    let sent: Vec<_> = out
        .to_robots
        .iter()
        .filter_map(|(_, m)| match m {
            ToRobot::Override(o) => Some(o),
            _ => None,
        })
        .collect();
    assert_eq!(
        (sent[0].region_id, sent[0].verdict, sent[0].stamp_s),
        (protocol::RegionId(5), Verdict::Traversable, 2.0)
    );
    assert!(matches!(paths(&out)[0].plan, Plan::Planned { .. }));
    assert_eq!(s.overrides()[0].time_s, 2.0);
    assert!(s.log().any(|e| e.text.contains("overrode region 5")));
    // A later map that contradicts the override does not win.
    let out = s.on_local_map(&a, soft(2, 3.0), now);
    assert!(
        matches!(paths(&out)[0].plan, Plan::Planned { .. }),
        "{:?}",
        paths(&out)[0].plan
    );
    let cell = s.map().index_of(Position::new(5.0, 5.0)).unwrap();
    assert_eq!(
        s.map().grid().at(crate::global_map::PLANNING, cell),
        Some(1.0)
    );
    // And the other way: impassable blocks the path again.
    let out = s
        .override_probe(Some(&a), ProbeId(1), Verdict::Impassable, "ops")
        .unwrap();
    assert!(matches!(paths(&out)[0].plan, Plan::NoPath { .. }));
    let snapshot = s.snapshot_json(now);
    assert_eq!(snapshot["probes"]["results"][0]["override"], "impassable");
}

#[test]
fn collapsibility_outranks_traversability_in_the_planning_layer() {
    let mut s = station(PolicyMode::Auto);
    let now = Instant::now();
    let a = id("alpha");
    let map = local_map(
        1,
        1.0,
        R,
        [1.0, 1.0],
        [20, 20],
        &["traversability", "collapsibility"],
        |layer, x, _| match layer {
            "traversability" => 0.8,
            _ if x < 1.5 => 0.3,
            _ => f32::NAN,
        },
    );
    s.on_local_map(&a, map, now);
    let plan = |x: f64| {
        s.map()
            .grid()
            .at_position(crate::global_map::PLANNING, Position::new(x, 1.2))
            .unwrap()
    };
    assert!((plan(1.2) - 0.7).abs() < 1e-6);
    assert!((plan(1.8) - 0.8).abs() < 1e-6);
}

#[test]
fn presence_follows_the_token_and_silence() {
    let mut s = station(PolicyMode::Auto);
    let t0 = Instant::now();
    let a = id("alpha");
    s.on_presence(&a, true, t0);
    assert!(s.robot(&a).unwrap().online);
    s.tick(t0 + Duration::from_millis(1000));
    assert!(s.robot(&a).unwrap().online);
    // Silent beyond the limit: offline though the token lingers.
    s.tick(t0 + SILENCE_OFFLINE + Duration::from_millis(10));
    assert!(!s.robot(&a).unwrap().online);
    assert!(s.robot(&a).unwrap().offline_reason.contains("silent"));
    let t1 = t0 + Duration::from_secs(3);
    s.on_pose(&a, pose(1, 1.0, 0.0, 0.0), t1);
    assert!(s.robot(&a).unwrap().online);
    s.on_presence(&a, false, t1);
    let robot = s.robot(&a).unwrap();
    assert!(!robot.online && robot.offline_reason.contains("token"));
    assert!(s.log().any(|e| e.text == "robot alpha online"));
}

#[test]
fn goals_and_commands_are_validated() {
    let mut s = station(PolicyMode::Auto);
    let now = Instant::now();
    let a = walking(&mut s, now);
    assert!(matches!(
        s.set_goal(&id("nobody"), 1.0, 1.0, 0.3),
        Err(MissionError::NotFound(_))
    ));
    assert!(matches!(
        s.set_goal(&a, 11.0, 1.0, 0.3),
        Err(MissionError::Invalid(_))
    ));
    let out = s.set_stopped(&a, true, "operator").unwrap();
    assert!(
        out.to_robots
            .iter()
            .any(|(_, m)| matches!(m, ToRobot::Stop(c) if c.stop))
    );
    assert!(s.robot(&a).unwrap().stopped);
    let out = s.set_stopped(&a, false, "").unwrap();
    assert!(
        out.to_robots
            .iter()
            .any(|(_, m)| matches!(m, ToRobot::Stop(c) if !c.stop))
    );
    assert_eq!(paths(&out).len(), 1);
}

/// The station keeps each robot's prepared window and its costs to the goal between plans
/// (`RobotPlanner`): every replan must cost what a planner starting afresh on the same map finds,
/// as maps come in with better and worse ground, walls appear and go, and an override lands.
#[test]
fn replans_that_keep_their_work_match_fresh_plans() {
    let mut s = station(PolicyMode::Auto);
    let now = Instant::now();
    let a = walking(&mut s, now);
    let mut at = [2.0, 5.0];
    let config = s.config().terrain.planner;
    let margin = s.config().map.planning_margin_m;
    let mut compared = 0;
    for k in 0..24u64 {
        // Rough ground that shifts from map to map, and a wall that comes and goes.
        let wall = k % 6 >= 3;
        let map = t_map(10 + k, 1.0 + 0.2 * k as f64, move |x, y| {
            if wall && (5.0..5.2).contains(&x) && (2.0..6.5).contains(&y) {
                return 0.0;
            }
            let wave = ((x * 1.3 + k as f64 * 0.7).sin() * (y * 0.9).cos()) as f32;
            (0.7 + 0.25 * wave).clamp(0.1, 1.0)
        });
        if k == 12 {
            // The operator marks a patch near the path impassable.
            s.on_probe_request(&a, probe_request(1, 5, 3.0, [3.5, 4.0], [4.0, 6.0]), now);
            s.override_probe(None, ProbeId(1), Verdict::Impassable, "ops")
                .unwrap();
        }
        s.on_local_map(&a, map, now);
        let robot = s.robot(&a).unwrap();
        let fresh = crate::planning::RobotPlanner::default().plan(
            s.map(),
            &config,
            margin,
            Position::new(at[0], at[1]),
            Position::new(8.0, 5.0),
            0.3,
        );
        match (&robot.path, fresh) {
            (Some(kept), Ok(fresh)) => {
                assert!(
                    (kept.cost - fresh.cost).abs() <= 1e-9 * fresh.cost,
                    "map {k}: kept {} vs fresh {}",
                    kept.cost,
                    fresh.cost
                );
                compared += 1;
                // Walk 0.2 m along the path.
                let [x, y] = kept.waypoints[1];
                let d = (x - at[0]).hypot(y - at[1]).max(1e-9);
                let step = (0.2 / d).min(1.0);
                at = [at[0] + (x - at[0]) * step, at[1] + (y - at[1]) * step];
                s.on_pose(&a, pose(2 + k, 1.1 + 0.2 * k as f64, at[0], at[1]), now);
            }
            (kept, fresh) => panic!(
                "map {k}: kept {:?} vs fresh {fresh:?}",
                kept.as_ref().map(|p| p.cost)
            ),
        }
    }
    assert!(compared >= 20, "{compared}");
    let (builds, lowered) = s.robot(&a).unwrap().planner_stats();
    assert!(
        builds >= 1 && lowered > 0,
        "built {builds}, lowered {lowered}"
    );
}

/// The whole 10 x 10 m: firm ground, and a river of unprobed water across it at x in
/// [4.5, 5.5); probes (collapsibility discs of 0.3 m) at `probes` (x, y, C).
fn river_map(seq: u64, probes: &[(f64, f64, f32)]) -> protocol::LocalMap {
    let probes = probes.to_vec();
    local_map(
        seq,
        1.0 + seq as f64 * 0.2,
        R,
        [0.0, 0.0],
        [200, 200],
        &[
            "traversability",
            "traversability_variance",
            WATER,
            "collapsibility",
        ],
        move |layer, x, y| {
            let river = (4.5..5.5).contains(&x);
            match layer {
                "traversability" if river => 0.3,
                "traversability" => 0.9,
                "traversability_variance" => 0.01,
                WATER if river => 1.0,
                WATER => 0.0,
                _ => probes
                    .iter()
                    .find(|(px, py, _)| river && (x - px).hypot(y - py) <= 0.3)
                    .map_or(f32::NAN, |p| p.2),
            }
        },
    )
}

/// The path's cells in the river, as world positions.
fn river_crossing(s: &Station, a: &RobotId) -> Vec<Position> {
    let g = *s.map().geometry();
    s.robot(a)
        .unwrap()
        .path_cells
        .iter()
        .map(|&k| g.position_of(Index::new(k % g.width, k / g.width)))
        .filter(|p| (4.5..5.5).contains(&p.x))
        .collect()
}

#[test]
fn ground_near_a_probe_that_collapsed_is_avoided_while_another_way_exists() {
    let mut s = station(PolicyMode::Auto);
    let now = Instant::now();
    let a = walking(&mut s, now);
    let radius = s.config().map.likely_collapse_radius_m;
    // The river, found deep where the straight way crosses it.
    s.on_local_map(&a, river_map(1, &[(4.8, 5.0, 0.99)]), now);
    let robot = s.robot(&a).unwrap();
    assert!(robot.path.is_some(), "{:?}", robot.no_path);
    assert!(!robot.through_likely_collapse);
    let crossing = river_crossing(&s, &a);
    assert!(!crossing.is_empty());
    for p in &crossing {
        assert!(
            (p.y - 5.0).abs() > radius - 0.1,
            "crosses at ({:.2}, {:.2}), within {radius} m of the deep spot",
            p.x,
            p.y
        );
    }
    // A probe that held 0.8 m from the deep one speaks for the ground nearer it: the planner
    // may cross there.
    s.on_local_map(&a, river_map(2, &[(4.8, 5.0, 0.99), (4.8, 5.9, 0.0)]), now);
    let preferred = |x: f64, y: f64| {
        let c = s.map().index_of(Position::new(x, y)).unwrap();
        s.map().preferred()[c.y * s.map().geometry().width + c.x]
    };
    assert!(preferred(5.2, 6.0) > 0.05, "{}", preferred(5.2, 6.0));
    assert_eq!(preferred(5.2, 4.6), 0.0);
    // Deep wherever it was probed, every 2 m along it (no probe held): no way keeps off ground
    // near a deep probe, and the planner crosses unprobed water after all (not `no_path`).
    let mut s = station(PolicyMode::Auto);
    let a = walking(&mut s, now);
    let everywhere: Vec<_> = (0..5).map(|k| (4.8, 1.0 + 2.0 * k as f64, 0.99)).collect();
    s.on_local_map(&a, river_map(3, &everywhere), now);
    let robot = s.robot(&a).unwrap();
    assert!(robot.path.is_some(), "{:?}", robot.no_path);
    assert!(robot.through_likely_collapse);
    assert!(!river_crossing(&s, &a).is_empty());
}

/// A robot at `at` in a field walled at 1 and 9 m, with a wall across x = 5 open where `open(y)`
/// says, and the goal (8, 5) beyond it.
fn before_wall(at: [f64; 2], open: impl Fn(f64) -> bool) -> (Station, RobotId, Instant) {
    let mut s = station(PolicyMode::Auto);
    let now = Instant::now();
    let a = id("alpha");
    s.on_presence(&a, true, now);
    s.on_pose(&a, pose(1, 1.0, at[0], at[1]), now);
    s.keep_within([1.0, 1.0], [9.0, 9.0]);
    let wall = |x: f64, y: f64| {
        if (4.9..5.1).contains(&x) && !open(y) {
            0.0
        } else {
            1.0
        }
    };
    s.on_local_map(&a, t_map(1, 1.0, wall), now);
    s.set_goal(&a, 8.0, 5.0, 0.3).unwrap();
    (s, a, now)
}

fn status(stamp_s: f64, mode: protocol::RobotMode, reason: &str) -> RobotStatus {
    RobotStatus {
        stamp_s,
        mode,
        reason: reason.to_owned(),
        goal_id: None,
        goal_reached: false,
        path_age_s: None,
        last_path_seq: None,
        probes_completed: 0,
        maps_published: 0,
        commands_obeyed: 0,
        commands_refused: 0,
    }
}

/// A robot that gets stuck walking where the map shows a way (a gate its body did not find):
/// the ground ahead on its path closes for it, so the base station answers another way, then
/// `no_path` when it is stuck there too; a new goal opens both again. A robot stuck while it
/// waits for a decision closes nothing.
#[test]
fn a_robot_stuck_on_its_path_closes_the_ground_ahead_and_gets_another_way_or_none() {
    use protocol::RobotMode::{Stuck, Walking};
    // A wall at x = 5 with two narrow gaps (0.75 m, y = 5 and y = 7.5), everything else free.
    let gaps = |y: f64| (y - 5.0).abs() < 0.375 || (y - 7.5).abs() < 0.375;
    let (mut s, a, now) = before_wall([4.2, 5.0], gaps);
    let crossing = |s: &Station| {
        let w = &s
            .robot(&a)
            .unwrap()
            .path
            .as_ref()
            .expect("a path")
            .waypoints;
        w.windows(2)
            .find(|p| p[0][0] <= 5.0 && p[1][0] >= 5.0)
            .map(|p| {
                p[0][1] + (5.0 - p[0][0]) / (p[1][0] - p[0][0]).max(1e-9) * (p[1][1] - p[0][1])
            })
            .expect("the path crosses the wall")
    };
    assert!((crossing(&s) - 5.0).abs() < 0.2);
    // Waiting for a decision and then stuck: nothing closes.
    s.on_status(
        &a,
        status(2.0, protocol::RobotMode::WaitingForApproval, "probe 1"),
        now,
    );
    s.on_status(&a, status(62.0, Stuck, "no progress"), now);
    assert!(s.robot(&a).unwrap().planner.impasses().is_empty());
    // Walking, then stuck: the near gap closes; the path takes the far one.
    s.on_status(&a, status(63.0, Walking, "following the path"), now);
    let out = s.on_status(&a, status(123.0, Stuck, "no progress"), now);
    assert_eq!(paths(&out).len(), 1, "replanned at once");
    let closed = s.robot(&a).unwrap().planner.impasses().to_vec();
    assert_eq!(closed.len(), 1);
    let c = closed[0].centre;
    assert!(
        (c[0] - 4.2).hypot(c[1] - 5.0) > 0.7,
        "{c:?} is clear of the robot"
    );
    assert!((crossing(&s) - 7.5).abs() < 0.2);
    // Walking the new way, stuck at the far gate: no way is left.
    s.on_pose(&a, pose(2, 130.0, 4.3, 7.5), now);
    s.on_status(&a, status(130.0, Walking, "following the path"), now);
    let out = s.on_status(&a, status(190.0, Stuck, "no progress"), now);
    let p = paths(&out);
    let Plan::NoPath { reason } = &p[0].plan else {
        panic!("{:?}", p[0].plan)
    };
    assert!(reason.contains("2 place(s) closed"), "{reason}");
    // A new goal opens them again.
    s.set_goal(&a, 8.0, 5.2, 0.3).unwrap();
    assert!(s.robot(&a).unwrap().planner.impasses().is_empty());
    assert!(s.robot(&a).unwrap().path.is_some());
    assert_eq!(
        s.snapshot_json(now)["robots"][0]["impasses"],
        serde_json::json!([])
    );
}

/// A robot that stays stuck after a closure (the closure missed where its body failed: the gate
/// lies farther along) gets the next stretch of its path closed every `IMPASSE_REPEAT_S`, until
/// the way it could not take is shut and the base station says so.
#[test]
fn a_robot_still_stuck_gets_the_next_stretch_closed_until_no_way_is_left() {
    use protocol::RobotMode::{Stuck, Walking};
    // One narrow gate (0.75 m) at y = 5 in a wall at x = 5, 2.4 m ahead of the robot.
    let (mut s, a, now) = before_wall([2.5, 5.0], |y| (y - 5.0).abs() < 0.375);
    s.on_status(&a, status(2.0, Walking, "following the path"), now);
    s.on_status(&a, status(62.0, Stuck, "no progress"), now);
    assert_eq!(s.robot(&a).unwrap().planner.impasses().len(), 1);
    // Stuck again sooner than the repeat: nothing more.
    s.on_status(&a, status(70.0, Stuck, "no progress"), now);
    assert_eq!(s.robot(&a).unwrap().planner.impasses().len(), 1);
    let mut t = 62.0;
    while s.robot(&a).unwrap().no_path.is_none() {
        t += IMPASSE_REPEAT_S + 1.0;
        assert!(t < 62.0 + 12.0 * IMPASSE_REPEAT_S, "still a path at {t} s");
        s.on_status(&a, status(t, Stuck, "no progress"), now);
    }
    let closed = s.robot(&a).unwrap().planner.impasses().to_vec();
    assert!(closed.len() >= 2, "{closed:?}");
    // Each closure lies outside the ones before it, and clear of the robot.
    for (k, c) in closed.iter().enumerate() {
        assert!((c.centre[0] - 2.5).hypot(c.centre[1] - 5.0) > 0.7, "{c:?}");
        for d in &closed[..k] {
            assert!((c.centre[0] - d.centre[0]).hypot(c.centre[1] - d.centre[1]) > d.radius_m);
        }
    }
}

/// A goal is refused only when no cell within its tolerance (less a cell) can take the
/// footprint: a goal 0.3 m before a wall is taken with a tolerance of 0.3 m (the planner
/// reaches it at the nearest such cell, `planning::takeable_goal`), not with 0.05 m, and a goal
/// on the wall never; each refusal leaves the current goal standing.
#[test]
fn a_goal_beside_a_wall_is_refused_only_when_its_tolerance_holds_no_takeable_cell() {
    let mut s = station(PolicyMode::Auto);
    let now = Instant::now();
    let a = walking(&mut s, now);
    let wall = t_map(
        2,
        1.0,
        |x, _| if (5.0..5.2).contains(&x) { 0.0 } else { 1.0 },
    );
    s.on_local_map(&a, wall, now);
    let refused = |r: Result<Outputs, MissionError>| match r {
        Err(MissionError::Invalid(why)) => why,
        other => panic!("expected a refusal, got {:?}", other.map(|_| ())),
    };
    let why = refused(s.set_goal(&a, 5.1, 5.0, 0.3));
    assert!(
        why.contains("impassable") && why.contains("stands"),
        "{why}"
    );
    let why = refused(s.set_goal(&a, 4.7, 5.0, 0.05));
    assert!(why.contains("footprint"), "{why}");
    let standing = s.robot(&a).unwrap().goal.clone().unwrap();
    assert_eq!((standing.x_m, standing.y_m), (8.0, 5.0));
    s.set_goal(&a, 4.7, 5.0, 0.3).unwrap();
    assert_eq!(s.robot(&a).unwrap().goal.as_ref().unwrap().x_m, 4.7);
}
