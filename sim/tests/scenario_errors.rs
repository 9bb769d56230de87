//! Every error of the contract's "Errors" section, and the validation rules around it: each case
//! is a file and a substring its message must contain (the message always names the file).

// Test helpers outside `#[test]` functions unwrap too: a failure there is a failed test.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use sim::scenario::{Scenario, Surface};

const ROBOT: &str = "[robot]\nstart_m = [1.0, 1.0]\ngoal_m = [9.0, 9.0]\n";

fn head() -> String {
    top("")
}

/// A valid head with extra top-level keys before `[robot]`.
fn top(extra: &str) -> String {
    format!("name = \"t\"\nsize_m = [10.0, 10.0]\n{extra}\n{ROBOT}")
}

fn parse(text: &str) -> Result<Scenario, sim::scenario::ScenarioError> {
    Scenario::from_toml_str(
        text,
        Path::new("bad.toml"),
        Path::new(env!("CARGO_MANIFEST_DIR")),
    )
}

/// The file must be refused with a message naming the file, the given field path and the given
/// expectation.
fn check(text: &str, field_path: &str, expected: &str) {
    match parse(text) {
        Ok(_) => panic!("accepted a bad file (wanted {field_path}):\n{text}"),
        Err(e) => {
            let msg = e.to_string();
            assert!(msg.starts_with("bad.toml: "), "no file in {msg:?}");
            assert_eq!(e.field_path, field_path, "message: {msg}");
            assert!(msg.contains(expected), "{msg:?} lacks {expected:?}");
        }
    }
}

fn region(body: &str) -> String {
    format!("{}[[region]]\nname = \"r\"\n{body}\n", head())
}

#[test]
fn missing_keys() {
    check(
        &format!("size_m = [10.0, 10.0]\n{ROBOT}"),
        "name",
        "required key missing",
    );
    check(
        &format!("name = \"t\"\n{ROBOT}"),
        "size_m",
        "required key missing",
    );
    check(
        "name = \"t\"\nsize_m = [10.0, 10.0]\n",
        "robot",
        "required key missing",
    );
    check(
        "name = \"t\"\nsize_m = [10.0, 10.0]\n[robot]\ngoal_m = [1.0, 1.0]\n",
        "robot.start_m",
        "required key missing",
    );
    check(
        "name = \"t\"\nsize_m = [10.0, 10.0]\n[robot]\nstart_m = [1.0, 1.0]\n",
        "robot.goal_m",
        "required key missing",
    );
    check(
        &region("surface = \"soil\""),
        "region[0].shape",
        "required key missing",
    );
    check(
        &region("shape = { rect = { min_m = [1.0, 1.0], max_m = [2.0, 2.0] } }"),
        "region[0].surface",
        "required key missing",
    );
    check(
        &format!(
            "{}[[region]]\nsurface = \"soil\"\nshape = {{ rect = {{ min_m = [1.0, 1.0], max_m = [2.0, 2.0] }} }}\n",
            head()
        ),
        "region[0].name",
        "required key missing",
    );
    check(
        &region("surface = \"soil\"\nshape = { circle = { center_m = [5.0, 5.0] } }"),
        "region[0].shape.circle.radius_m",
        "required key missing",
    );
    check(
        &format!("{}[ground.heightmap]\nfile = \"x.png\"\n", head()),
        "ground.heightmap.height_range_m",
        "required key missing",
    );
}

#[test]
fn wrong_types() {
    check(
        &format!("name = 3\nsize_m = [10.0, 10.0]\n{ROBOT}"),
        "name",
        "found integer 3",
    );
    check(
        &format!("name = \"t\"\nsize_m = \"big\"\n{ROBOT}"),
        "size_m",
        "found string",
    );
    check(
        &format!("name = \"t\"\nsize_m = [10.0]\n{ROBOT}"),
        "size_m",
        "[x, y]",
    );
    check(
        &format!("name = \"t\"\nsize_m = [10.0, \"y\"]\n{ROBOT}"),
        "size_m[1]",
        "a number",
    );
    check(&top("seed = 1.5"), "seed", "an integer, found float 1.5");
    check(
        "name = \"t\"\nsize_m = [10.0, 10.0]\nrobot = 5\n",
        "robot",
        "a [robot] table",
    );
    check(
        &head().replace("start_m = [1.0, 1.0]", "start_m = [1.0, true]"),
        "robot.start_m[1]",
        "found boolean",
    );
    check(
        &format!("{}max_speed_mps = \"fast\"\n", head()),
        "robot.max_speed_mps",
        "a number, found string",
    );
    check(&top("region = 3"), "region", "array of [[region]]");
    check(
        &region(
            "surface = \"soil\"\nshape = { circle = { center_m = [5.0, 5.0], radius_m = \"1\" } }",
        ),
        "region[0].shape.circle.radius_m",
        "a number",
    );
    check(
        &region(
            "surface = \"soil\"\nshape = { rect = { min_m = [1.0, 1.0], max_m = [2.0, 2.0] } }\ncolor = [300, 0, 0]",
        ),
        "region[0].color[0]",
        "0..255",
    );
    check(
        &region("surface = 7\nshape = { rect = { min_m = [1.0, 1.0], max_m = [2.0, 2.0] } }"),
        "region[0].surface",
        "a surface",
    );
    check(
        &format!("{}[ground]\nheight_m = [1]\n", head()),
        "ground.height_m",
        "a number, found an array",
    );
    check(
        "name = \"t\"\nsize_m = [10.0, 10.0\n",
        "(file)",
        "valid TOML",
    );
}

#[test]
fn unknown_surface_and_bad_values() {
    check(
        &region(
            "surface = \"lava\"\nshape = { rect = { min_m = [1.0, 1.0], max_m = [2.0, 2.0] } }",
        ),
        "region[0].surface",
        "unknown surface \"lava\"",
    );
    check(
        &format!("{}[ground]\nsurface = \"obstacle\"\n", head()),
        "ground.surface",
        "other than \"obstacle\"",
    );
    check(
        &format!("{}[ground]\nsurface = \"ice\"\n", head()),
        "ground.surface",
        "unknown surface",
    );
    check(
        &format!("name = \"Big World\"\nsize_m = [10.0, 10.0]\n{ROBOT}"),
        "name",
        "[a-z0-9-]+",
    );
    check(
        &format!("name = \"\"\nsize_m = [10.0, 10.0]\n{ROBOT}"),
        "name",
        "[a-z0-9-]+",
    );
    check(
        &format!("name = \"t\"\nsize_m = [0.0, 10.0]\n{ROBOT}"),
        "size_m[0]",
        "(0, 500]",
    );
    check(
        &format!("name = \"t\"\nsize_m = [10.0, 501.0]\n{ROBOT}"),
        "size_m[1]",
        "(0, 500]",
    );
    check(
        &region(
            "surface = \"soil\"\nshape = { circle = { center_m = [5.0, 5.0], radius_m = -1.0 } }",
        ),
        "region[0].shape.circle.radius_m",
        "a radius > 0",
    );
    check(
        &region(
            "surface = \"water\"\ndepth_m = -0.2\nshape = { rect = { min_m = [1.0, 1.0], max_m = [2.0, 2.0] } }",
        ),
        "region[0].depth_m",
        ">= 0",
    );
    check(
        &region(
            "surface = \"plants\"\nstiffness_n_per_m = -5\nshape = { rect = { min_m = [1.0, 1.0], max_m = [2.0, 2.0] } }",
        ),
        "region[0].stiffness_n_per_m",
        ">= 0",
    );
    check(
        &region(
            "surface = \"soil\"\nroughness_m = -0.1\nshape = { rect = { min_m = [1.0, 1.0], max_m = [2.0, 2.0] } }",
        ),
        "region[0].roughness_m",
        ">= 0",
    );
    check(
        &region(
            "surface = \"obstacle\"\nheight_m = -1\nshape = { rect = { min_m = [3.0, 3.0], max_m = [4.0, 4.0] } }",
        ),
        "region[0].height_m",
        "obstacle height >= 0",
    );
    check(
        &format!("{}[ground]\nstiffness_n_per_m = -1\n", head()),
        "ground.stiffness_n_per_m",
        ">= 0",
    );
    check(
        &format!("name = \"t\"\nsize_m = [10.0, 10.0]\ntime_limit_s = 0\n{ROBOT}"),
        "time_limit_s",
        "> 0",
    );
    check(
        &region(
            "surface = \"soil\"\nshape = { rect = { min_m = [2.0, 1.0], max_m = [1.0, 2.0] } }",
        ),
        "region[0].shape.rect.max_m",
        "greater than min_m",
    );
    check(
        &region("surface = \"soil\"\nshape = { square = { side_m = 1.0 } }"),
        "region[0].shape",
        "unknown shape kind \"square\"",
    );
    check(
        &region(
            "surface = \"soil\"\nshape = { rect = { min_m = [1.0, 1.0], max_m = [2.0, 2.0] }, circle = { center_m = [5.0, 5.0], radius_m = 1.0 } }",
        ),
        "region[0].shape",
        "exactly one kind",
    );
    check(
        &region(
            "surface = \"soil\"\nslope = { gradient = 0.3 }\nshape = { rect = { min_m = [1.0, 1.0], max_m = [2.0, 2.0] } }",
        ),
        "region[0].slope.gradient",
        "[x, y]",
    );
}

#[test]
fn polygons_must_be_simple_with_three_points() {
    check(
        &region(
            "surface = \"soil\"\nshape = { polygon = { points_m = [[1.0, 1.0], [2.0, 2.0]] } }",
        ),
        "region[0].shape.polygon.points_m",
        "at least 3 points, found 2",
    );
    check(
        &region(
            "surface = \"soil\"\nshape = { polygon = { points_m = [[1.0, 1.0], [3.0, 3.0], [3.0, 1.0], [1.0, 3.0]] } }",
        ),
        "region[0].shape.polygon.points_m",
        "a simple polygon",
    );
    check(
        &region(
            "surface = \"soil\"\nshape = { polygon = { points_m = [[1.0, 1.0], [2.0, 1.0], [3.0, 1.0]] } }",
        ),
        "region[0].shape.polygon.points_m",
        "a simple polygon",
    );
    check(
        &region(
            "surface = \"soil\"\nshape = { polygon = { points_m = [[1.0, 1.0], [2.0, 1.0], [\"a\", 1.0]] } }",
        ),
        "region[0].shape.polygon.points_m[2][0]",
        "a number",
    );
}

#[test]
fn shapes_outside_the_world() {
    check(
        &region(
            "surface = \"soil\"\nshape = { rect = { min_m = [8.0, 8.0], max_m = [11.0, 9.0] } }",
        ),
        "region[0].shape.rect",
        "inside the world",
    );
    check(
        &region(
            "surface = \"soil\"\nshape = { circle = { center_m = [0.5, 5.0], radius_m = 1.0 } }",
        ),
        "region[0].shape.circle",
        "inside the world",
    );
    check(
        &region(
            "surface = \"soil\"\nshape = { polygon = { points_m = [[1.0, 1.0], [2.0, -1.0], [3.0, 1.0]] } }",
        ),
        "region[0].shape.polygon",
        "inside the world",
    );
    // Touching the border is inside.
    assert!(
        parse(&region(
            "surface = \"soil\"\nshape = { rect = { min_m = [0.0, 0.0], max_m = [10.0, 0.5] } }"
        ))
        .is_ok()
    );
}

#[test]
fn start_or_goal_inside_an_obstacle_or_outside_the_world() {
    check(
        &region(
            "surface = \"obstacle\"\nheight_m = 1\nshape = { circle = { center_m = [1.0, 1.0], radius_m = 0.5 } }",
        ),
        "robot.start_m",
        "inside obstacle region[0] \"r\"",
    );
    check(
        &region(
            "surface = \"obstacle\"\nshape = { rect = { min_m = [8.5, 8.5], max_m = [9.5, 9.5] } }",
        ),
        "robot.goal_m",
        "outside every obstacle",
    );
    check(
        &head().replace("goal_m = [9.0, 9.0]", "goal_m = [12.0, 9.0]"),
        "robot.goal_m",
        "inside the world",
    );
    // A later region over the obstacle frees the start.
    let text = format!(
        "{}[[region]]\nname = \"gap\"\nsurface = \"soil\"\nshape = {{ circle = {{ center_m = [1.0, 1.0], radius_m = 0.2 }} }}\n",
        region(
            "surface = \"obstacle\"\nshape = { circle = { center_m = [1.0, 1.0], radius_m = 0.5 } }"
        )
    );
    assert!(parse(&text).is_ok());
}

#[test]
fn duplicate_region_names() {
    let text = format!(
        "{}[[region]]\nname = \"r\"\nsurface = \"rock\"\nshape = {{ rect = {{ min_m = [3.0, 3.0], max_m = [4.0, 4.0] }} }}\n",
        region("surface = \"soil\"\nshape = { rect = { min_m = [1.0, 1.0], max_m = [2.0, 2.0] } }")
    );
    check(&text, "region[1].name", "unique within the file");
}

#[test]
fn heightmaps_missing_or_not_grayscale() {
    check(
        &format!(
            "{}[ground.heightmap]\nfile = \"nowhere.png\"\nheight_range_m = [0.0, 1.0]\n",
            head()
        ),
        "ground.heightmap.file",
        "is missing",
    );
    check(
        &format!(
            "{}[ground.heightmap]\nfile = \"Cargo.toml\"\nheight_range_m = [0.0, 1.0]\n",
            head()
        ),
        "ground.heightmap.file",
        "an 8 or 16 bit grayscale PNG",
    );
    check(
        &format!(
            "{}[ground.heightmap]\nfile = \"x.png\"\nheight_range_m = [1.0, 0.0]\n",
            head()
        ),
        "ground.heightmap.height_range_m",
        "low <= high",
    );
}

#[test]
fn missing_file_is_refused() {
    let e = Scenario::load(Path::new("/nonexistent/s.toml")).unwrap_err();
    assert!(
        e.to_string()
            .contains("/nonexistent/s.toml: (file): expected a readable scenario file")
    );
}

#[test]
fn defaults_apply_and_unknown_keys_warn() {
    let s = parse(&format!(
        "{}[[region]]\nname = \"rocks\"\nsurface = \"rock\"\nshape = {{ rect = {{ min_m = [1.0, 1.0], max_m = [2.0, 2.0] }} }}\nglitter = true\ncanopy_m = 0.3\n\
         [[region]]\nname = \"pond\"\nsurface = \"water\"\nshape = {{ rect = {{ min_m = [3.0, 3.0], max_m = [4.0, 4.0] }} }}\n",
        top("future_key = 1").replace("[robot]", "[robot]\nfuture_key = 2")
    ))
    .unwrap();
    assert_eq!(s.seed, 0);
    assert_eq!(s.time_limit_s, 600.0);
    assert_eq!(s.robot.goal_tolerance_m, 0.3);
    assert_eq!(s.robot.mass_kg, 25.0);
    assert_eq!((s.robot.body_length_m, s.robot.body_width_m), (0.65, 0.31));
    assert_eq!(s.robot.max_speed_mps, 0.4);
    assert_eq!(s.robot.max_wade_depth_m, 0.15);
    assert_eq!(s.robot.min_support_stiffness_n_per_m, 2500.0);
    assert!((s.robot.max_slope_rad - 30f64.to_radians()).abs() < 1e-12);
    assert_eq!(s.ground.surface, Surface::Soil);
    assert_eq!(
        (
            s.ground.height_m,
            s.ground.stiffness_n_per_m,
            s.ground.roughness_m
        ),
        (0.0, 5000.0, 0.0)
    );
    let rocks = &s.regions[0];
    assert_eq!(
        (rocks.stiffness_n_per_m, rocks.roughness_m),
        (20000.0, 0.05)
    );
    let pond = &s.regions[1];
    assert_eq!(
        (pond.depth_m, pond.stiffness_n_per_m, pond.canopy_m),
        (0.3, 5000.0, 0.2)
    );
    let w = s.warnings.join("\n");
    for key in [
        "future_key: unknown",
        "robot.future_key",
        "region[0].glitter",
        "region[0].canopy_m",
    ] {
        assert!(w.contains(key), "no warning for {key}: {w}");
    }
    assert_eq!(s.sensors.camera.width, 424);
}

#[test]
fn sensors_override_the_defaults() {
    let s = parse(&format!(
        "{}[sensors.camera]\nwidth = 64\nheight = 48\n[sensors.probe]\nforce_noise_n = 0\n",
        head()
    ))
    .unwrap();
    assert_eq!((s.sensors.camera.width, s.sensors.camera.height), (64, 48));
    assert_eq!(s.sensors.probe.force_noise_n, 0.0);
    check(
        &format!("{}[sensors.camera]\nwidth = 6.5\n", head()),
        "sensors.camera.width",
        "whole number of pixels",
    );
}

#[test]
fn every_repo_and_shared_scenario_loads() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut count = 0;
    for dir in [
        root.join("scenarios"),
        root.join("scenarios/more"),
        root.join("../shared/scenarios"),
    ] {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for entry in entries {
            let path = entry.unwrap().path();
            // `expected.toml` is the suite's manifest of outcomes (base-station/src/sweep.rs),
            // not a scenario.
            if path.extension().is_some_and(|e| e == "toml") && !path.ends_with("expected.toml") {
                let s = Scenario::load(&path).unwrap_or_else(|e| panic!("{e}"));
                assert!(
                    s.warnings.is_empty(),
                    "{}: {:?}",
                    path.display(),
                    s.warnings
                );
                count += 1;
            }
        }
    }
    assert!(count >= 3, "found only {count} scenarios");
}
