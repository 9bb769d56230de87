//! Each robot's mission as the base station saves it beside the global map, under the map
//! file's `extra["robots"]`, and reads it back when it restarts (`serve` without `--fresh-map`).
//!
//! One typed record per robot, [`SavedRobot`], written and read by the same types so that the
//! layout cannot drift between the writer and the reader:
//!
//! ```json
//! {"id": "alpha",
//!  "pose": {"x_m": 2.0, "y_m": 5.0, "heading_rad": 0.0, "stamp_s": 1.0},
//!  "goal": {"x_m": 8.0, "y_m": 5.0, "tolerance_m": 0.3},
//!  "path": {"start": [2.0, 5.0], "waypoints": [[2.0, 5.0], ...], "cost": 6.1, "length_m": 6.0,
//!           "map_seq": 3},
//!  "no_path": null,
//!  "stopped": false}
//! ```
//!
//! `pose`, `goal`, `path` and `no_path` are `null` when the robot has none. Files written before
//! the stop was saved have no `stopped` (not stopped), and files without `robots` no missions.
//! [`read`] refuses a malformed record with its field path (`robots[1].goal.x_m: invalid type:
//! string "a", expected f64`), and so a value that the types admit but a mission cannot hold (a
//! tolerance that is not positive, a coordinate beyond [`MAX_COORD_M`], a robot saved twice),
//! so that the caller can refuse the whole file before changing anything.

use std::collections::BTreeMap;

use protocol::RobotId;
use protocol::validate::MAX_COORD_M;
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

use crate::state::Robot;

/// Where the missions are in the map file's `extra`.
pub const ROBOTS_KEY: &str = "robots";

/// One robot's entry in `extra["robots"]`. Only `id`, `goal` and `stopped` are restored; the
/// pose, the path and why there is none are there for tools reading the file (`base-station
/// plan` replans from the path's `start` and `map_seq`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SavedRobot {
    pub id: RobotId,
    pub pose: Option<SavedPose>,
    pub goal: Option<SavedGoal>,
    pub path: Option<SavedPath>,
    pub no_path: Option<String>,
    /// Absent in files saved before stops were: not stopped.
    #[serde(default)]
    pub stopped: bool,
}

/// The robot's last pose, in the world frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SavedPose {
    pub x_m: f64,
    pub y_m: f64,
    pub heading_rad: f64,
    pub stamp_s: f64,
}

/// The operator's goal (its `goal_id` is not saved: a restarted station numbers goals anew).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SavedGoal {
    pub x_m: f64,
    pub y_m: f64,
    pub tolerance_m: f64,
}

/// The current plan: where it started, and the global map `seq` it was planned on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SavedPath {
    pub start: [f64; 2],
    pub waypoints: Vec<[f64; 2]>,
    pub cost: f64,
    pub length_m: f64,
    pub map_seq: u64,
}

/// Why the saved missions were refused: the field (`robots[1].goal.x_m`) and what is wrong.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("the saved map's {path}: {reason}")]
pub struct SavedMapError {
    pub path: String,
    pub reason: String,
}

impl SavedRobot {
    /// The robot's mission as saved.
    pub fn of(robot: &Robot) -> Self {
        Self {
            id: robot.id.clone(),
            pose: robot.pose.as_ref().map(|p| SavedPose {
                x_m: p.x_m,
                y_m: p.y_m,
                heading_rad: p.heading_rad,
                stamp_s: p.stamp_s,
            }),
            goal: robot.goal.as_ref().map(|g| SavedGoal {
                x_m: g.x_m,
                y_m: g.y_m,
                tolerance_m: g.tolerance_m,
            }),
            path: robot.path.as_ref().map(|p| SavedPath {
                start: p.start,
                waypoints: p.waypoints.clone(),
                cost: p.cost,
                length_m: p.length_m,
                map_seq: p.map_seq,
            }),
            no_path: robot.no_path.clone(),
            stopped: robot.stopped,
        }
    }
}

impl SavedGoal {
    /// What the types cannot say: both coordinates finite and within [`MAX_COORD_M`], the
    /// tolerance finite, positive and within it too (what the agent accepts of a goal).
    fn check(&self) -> Result<(), (&'static str, String)> {
        for (field, v) in [("x_m", self.x_m), ("y_m", self.y_m)] {
            if !(v.is_finite() && v.abs() <= MAX_COORD_M) {
                return Err((
                    field,
                    format!("{v} m is not a coordinate (finite, within ±{MAX_COORD_M} m)"),
                ));
            }
        }
        let t = self.tolerance_m;
        if !(t.is_finite() && t > 0.0 && t <= MAX_COORD_M) {
            return Err((
                "tolerance_m",
                format!("{t} m is not a tolerance (finite, positive, at most {MAX_COORD_M} m)"),
            ));
        }
        Ok(())
    }
}

/// The missions as `extra["robots"]` holds them.
pub fn to_value(robots: &[SavedRobot]) -> Value {
    // Cannot fail: every map in these types has string keys, and serde_json writes a number it
    // cannot represent as `null` rather than failing.
    serde_json::to_value(robots).unwrap_or_default()
}

/// The missions saved in a map file's `extra`, each checked; none when there is no `robots`
/// (files saved before missions were).
pub fn read(extra: &Map<String, Value>) -> Result<Vec<SavedRobot>, SavedMapError> {
    let Some(value) = extra.get(ROBOTS_KEY) else {
        return Ok(Vec::new());
    };
    let robots: Vec<SavedRobot> = serde_path_to_error::deserialize(value).map_err(|e| {
        let path = e.path().to_string();
        let path = match path.as_str() {
            "." => ROBOTS_KEY.to_owned(),
            p if p.starts_with('[') => format!("{ROBOTS_KEY}{p}"),
            p => format!("{ROBOTS_KEY}.{p}"),
        };
        SavedMapError {
            path,
            reason: e.into_inner().to_string(),
        }
    })?;
    let mut seen = BTreeMap::new();
    for (i, robot) in robots.iter().enumerate() {
        if let Some(first) = seen.insert(&robot.id, i) {
            return Err(SavedMapError {
                path: format!("{ROBOTS_KEY}[{i}].id"),
                reason: format!(
                    "robot {} is saved twice (also {ROBOTS_KEY}[{first}])",
                    robot.id
                ),
            });
        }
        if let Some(goal) = &robot.goal {
            goal.check().map_err(|(field, reason)| SavedMapError {
                path: format!("{ROBOTS_KEY}[{i}].goal.{field}"),
                reason,
            })?;
        }
    }
    Ok(robots)
}

#[cfg(test)]
mod tests {
    use std::time::Instant;

    use protocol::mapfile::MapFile;
    use serde_json::json;

    use super::*;
    use crate::config::BaseConfig;
    use crate::fixtures::pose;
    use crate::state::Station;

    /// A 10 x 10 m global map from (0, 0), small enough for debug-build tests.
    fn station() -> Station {
        let mut config = BaseConfig::default();
        config.map.origin_m = [0.0, 0.0];
        config.map.size_m = [10.0, 10.0];
        config.map.planning_margin_m = 1.0;
        Station::new(config).unwrap()
    }

    fn id(name: &str) -> RobotId {
        RobotId::new(name).unwrap()
    }

    /// A robot that has been heard from, at `(x, y)`.
    fn join(s: &mut Station, name: &str, x: f64, y: f64) -> RobotId {
        let (a, now) = (id(name), Instant::now());
        s.on_presence(&a, true, now);
        s.on_pose(&a, pose(1, 1.0, x, y), now);
        a
    }

    /// Each robot's id, goal (without its id) and stop, in id order.
    type Mission = (String, Option<[f64; 3]>, bool);

    fn missions(s: &Station) -> Vec<Mission> {
        s.robots()
            .map(|r| {
                let goal = r.goal.as_ref().map(|g| [g.x_m, g.y_m, g.tolerance_m]);
                (r.id.to_string(), goal, r.stopped)
            })
            .collect()
    }

    /// Alpha walks to (8, 5) and is stopped, bravo has no goal, charlie walks to (3, 7).
    fn three_missions() -> Station {
        let mut s = station();
        let a = join(&mut s, "alpha", 2.0, 5.0);
        join(&mut s, "bravo", 2.0, 3.0);
        let c = join(&mut s, "charlie", 2.0, 7.0);
        s.set_goal(&a, 8.0, 5.0, 0.3).unwrap();
        s.set_goal(&c, 3.0, 7.0, 0.5).unwrap();
        s.set_stopped(&a, true, "test").unwrap();
        s
    }

    /// Through the `.npz` bytes, as a restarted station reads it.
    fn round_trip(file: &MapFile) -> MapFile {
        MapFile::from_npz(&file.to_npz().unwrap()).unwrap()
    }

    /// `file` with its `robots` replaced.
    fn with_robots(file: &MapFile, robots: Value) -> MapFile {
        let mut file = file.clone();
        file.extra.insert(ROBOTS_KEY.into(), robots);
        file
    }

    fn refusal(s: &mut Station, file: &MapFile) -> String {
        let e = s.load_map(file).unwrap_err();
        assert!(e.downcast_ref::<SavedMapError>().is_some(), "{e:#}");
        e.to_string()
    }

    #[test]
    fn goals_and_stops_survive_a_save_and_a_load() {
        let saved = three_missions();
        let file = round_trip(&saved.map_file());
        let mut s = station();
        assert!(s.load_map(&file).unwrap().is_empty());
        assert_eq!(
            missions(&s),
            vec![
                ("alpha".into(), Some([8.0, 5.0, 0.3]), true),
                ("bravo".into(), None, false),
                ("charlie".into(), Some([3.0, 7.0, 0.5]), false),
            ]
        );
        assert_eq!(missions(&s), missions(&saved));
        // Restored goals are numbered anew, one each.
        let goal_ids: Vec<_> = s
            .robots()
            .filter_map(|r| r.goal.as_ref().map(|g| g.goal_id.0))
            .collect();
        assert_eq!(goal_ids.len(), 2);
        assert_ne!(goal_ids[0], goal_ids[1]);
    }

    #[test]
    fn the_saved_layout_is_the_one_files_already_hold() {
        let s = three_missions();
        let file = s.map_file();
        let robots = file.extra[ROBOTS_KEY].as_array().unwrap();
        assert_eq!(robots.len(), 3);
        let keys = |v: &Value| v.as_object().unwrap().keys().cloned().collect::<Vec<_>>();
        let mut want = vec!["id", "pose", "goal", "path", "no_path", "stopped"];
        want.sort_unstable();
        let mut got = keys(&robots[0]);
        got.sort_unstable();
        assert_eq!(got, want);
        let alpha = &robots[0];
        assert_eq!(alpha["id"], "alpha");
        assert_eq!(
            alpha["goal"],
            json!({"x_m": 8.0, "y_m": 5.0, "tolerance_m": 0.3})
        );
        assert_eq!(alpha["stopped"], true);
        let mut pose_keys = keys(&alpha["pose"]);
        pose_keys.sort_unstable();
        assert_eq!(pose_keys, ["heading_rad", "stamp_s", "x_m", "y_m"]);
        assert_eq!(alpha["pose"]["x_m"], 2.0);
        let bravo = &robots[1];
        assert_eq!(bravo["goal"], Value::Null);
        assert_eq!(bravo["path"], Value::Null);
        assert_eq!(bravo["stopped"], false);
        // Charlie's plan, with what `base-station plan` reads of it.
        let path = &robots[2]["path"];
        assert!(!path.is_null(), "{}", robots[2]);
        let mut path_keys = keys(path);
        path_keys.sort_unstable();
        assert_eq!(
            path_keys,
            ["cost", "length_m", "map_seq", "start", "waypoints"]
        );
        assert_eq!(path["start"], json!([2.0, 7.0]));
    }

    #[test]
    fn files_written_before_read_as_they_did() {
        let mut s = station();
        let mut file = round_trip(&s.map_file());
        // Before missions were saved: no `robots` at all.
        file.extra.remove(ROBOTS_KEY);
        assert!(s.load_map(&file).unwrap().is_empty());
        assert!(missions(&s).is_empty());
        // Before stops were: no `stopped`.
        let old = with_robots(
            &file,
            json!([{
                "id": "alpha",
                "pose": {"x_m": 2.0, "y_m": 5.0, "heading_rad": 0.5, "stamp_s": 3.0},
                "goal": {"x_m": 8.0, "y_m": 5.0, "tolerance_m": 0.3},
                "path": {"start": [2.0, 5.0], "waypoints": [[2.0, 5.0], [8.0, 5.0]],
                         "cost": 6.5, "length_m": 6.0, "map_seq": 4},
                "no_path": null,
            }, {
                "id": "bravo", "pose": null, "goal": null, "path": null,
                "no_path": "no goal",
            }]),
        );
        s.load_map(&round_trip(&old)).unwrap();
        assert_eq!(
            missions(&s),
            vec![
                ("alpha".into(), Some([8.0, 5.0, 0.3]), false),
                ("bravo".into(), None, false),
            ]
        );
    }

    #[test]
    fn a_malformed_mission_is_refused_with_its_field_path_and_changes_nothing() {
        let mut s = three_missions();
        let before = missions(&s);
        let seq = s.map().seq();
        let mut file = round_trip(&station().map_file());
        file.extra.insert("seq".into(), json!(seq + 40));
        let good = json!({"id": "delta", "pose": null,
                          "goal": {"x_m": 1.0, "y_m": 1.0, "tolerance_m": 0.3},
                          "path": null, "no_path": null, "stopped": true});
        let bad_goal = |goal: Value| {
            json!([good, {"id": "echo", "pose": null, "goal": goal, "path": null,
                          "no_path": null, "stopped": false}])
        };
        let cases = [
            (
                bad_goal(json!({"x_m": "a", "y_m": 1.0, "tolerance_m": 0.3})),
                r#"the saved map's robots[1].goal.x_m: invalid type: string "a", expected f64"#,
            ),
            (
                bad_goal(json!({"x_m": 1.0, "y_m": 1.0})),
                "the saved map's robots[1].goal: missing field `tolerance_m`",
            ),
            (
                bad_goal(json!({"x_m": 1.0, "y_m": 1.0, "tolerance_m": -0.5})),
                "the saved map's robots[1].goal.tolerance_m: -0.5 m is not a tolerance \
                 (finite, positive, at most 10000000 m)",
            ),
            (
                bad_goal(json!({"x_m": 1.0, "y_m": 2e7, "tolerance_m": 0.3})),
                "the saved map's robots[1].goal.y_m: 20000000 m is not a coordinate \
                 (finite, within ±10000000 m)",
            ),
            (
                json!([good, {"id": "Echo", "goal": null}]),
                "the saved map's robots[1].id: robot id must start with a-z or 0-9, not 'E'",
            ),
            (
                json!([good, {"id": "echo", "goal": null, "stopped": "yes"}]),
                r#"the saved map's robots[1].stopped: invalid type: string "yes", expected a boolean"#,
            ),
            (
                json!([good, {"id": "echo", "goal": null, "speed": 1.0}]),
                "the saved map's robots[1].speed: unknown field `speed`, expected one of `id`, \
                 `pose`, `goal`, `path`, `no_path`, `stopped`",
            ),
            (
                json!([good, good]),
                "the saved map's robots[1].id: robot delta is saved twice (also robots[0])",
            ),
            (
                json!({"delta": good}),
                "the saved map's robots: invalid type: map, expected a sequence",
            ),
        ];
        for (robots, want) in cases {
            let file = round_trip(&with_robots(&file, robots));
            assert_eq!(refusal(&mut s, &file), want);
            assert_eq!(missions(&s), before, "{want}");
            assert_eq!(s.map().seq(), seq, "the map was not taken over: {want}");
        }
        // The same file with the malformed robot left out is taken, map and all.
        s.load_map(&with_robots(&file, json!([good]))).unwrap();
        assert_eq!(s.map().seq(), seq + 40);
        assert!(missions(&s).contains(&("delta".into(), Some([1.0, 1.0, 0.3]), true)));
    }
}
