//! The `sim` binary: a bad file exits non-zero with the contract's message; a good one renders.

use std::process::Command;

fn sim() -> Command {
    Command::new(env!("CARGO_BIN_EXE_sim"))
}

#[test]
fn check_refuses_a_bad_file_with_file_path_and_expectation() {
    let dir = std::env::temp_dir().join(format!("sim-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let bad = dir.join("bad.toml");
    std::fs::write(
        &bad,
        "name = \"bad\"\nsize_m = [5.0, 5.0]\n[robot]\nstart_m = [1.0, 1.0]\ngoal_m = [4.0, 4.0]\n\
         [[region]]\nname = \"a\"\nsurface = \"soil\"\nshape = { rect = { min_m = [1.0, 1.0], max_m = [2.0, 2.0] } }\n\
         [[region]]\nname = \"b\"\nsurface = \"soil\"\nshape = { rect = { min_m = [1.0, 1.0], max_m = [2.0, 2.0] } }\n\
         [[region]]\nname = \"c\"\nsurface = \"soil\"\nshape = { circle = { center_m = [2.0, 2.0], radius_m = -1.0 } }\n",
    )
    .expect("write");
    let out = sim().arg("check").arg(&bad).output().expect("run sim");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bad.toml: region[2].shape.circle.radius_m: expected a radius > 0"),
        "{err}"
    );

    let out = sim()
        .args(["render", "--out"])
        .arg(&dir)
        .arg(&bad)
        .output()
        .expect("run sim");
    assert!(!out.status.success(), "render must refuse a bad file too");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn render_writes_the_two_pictures() {
    let dir = std::env::temp_dir().join(format!("sim-cli-render-{}", std::process::id()));
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/seed-lab.toml");
    let out = sim()
        .args(["render", scenario, "--size-px", "200", "--out"])
        .arg(&dir)
        .output()
        .expect("run sim");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for name in ["seed-lab-top.png", "seed-lab-camera.png"] {
        let bytes = std::fs::read(dir.join(name)).expect(name);
        assert_eq!(&bytes[1..4], b"PNG");
    }
    let out = sim().arg("--help").output().expect("run sim");
    assert!(String::from_utf8_lossy(&out.stdout).contains("render"));
    std::fs::remove_dir_all(&dir).ok();
}
