//! Golden wire-format tests: every message type's sample, encoded, must equal the checked-in
//! bytes in `tests/golden/`, and those bytes must still decode to the sample. A mismatch means
//! the wire format changed: if that is intended, regenerate with
//! `UPDATE_GOLDEN=1 cargo test -p protocol --test golden`, review the diff, and bump
//! `PROTOCOL_VERSION` if old peers cannot read the new bytes.

// Test code: a panic is how a test reports failure, helpers included (clippy's
// `allow-unwrap-in-tests` covers only `#[test]` functions).
#![allow(clippy::unwrap_used)]

mod common;

use std::io::Read;
use std::path::{Path, PathBuf};

use protocol::map::MAP_HEADER_LEN;
use protocol::{LocalMap, Message, decode};

fn golden_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden")
}

fn updating() -> bool {
    std::env::var_os("UPDATE_GOLDEN").is_some_and(|v| v == "1")
}

/// Compares `actual` with the golden file `name`, or rewrites the file under `UPDATE_GOLDEN=1`.
fn check_golden(name: &str, actual: &[u8]) {
    let path = golden_dir().join(name);
    if updating() {
        std::fs::write(&path, actual).unwrap();
        return;
    }
    let expected = std::fs::read(&path).unwrap_or_else(|e| {
        panic!(
            "cannot read golden file {}: {e}\nrun with UPDATE_GOLDEN=1 to create it",
            path.display()
        )
    });
    if name.ends_with(".bin") {
        check_map_bytes(name, &expected, actual);
    } else if expected != actual {
        panic!(
            "wire format of {name} changed.\n  golden: {}\n  now:    {}\n\
             If intended: UPDATE_GOLDEN=1 cargo test -p protocol --test golden",
            String::from_utf8_lossy(&expected),
            String::from_utf8_lossy(actual),
        );
    }
}

/// The map format is the header and the inflated payload; the deflate bytes in between are the
/// compressor's choice (another zlib version or backend may pick other, equally valid, bytes), so
/// those are compared only when they differ.
fn check_map_bytes(name: &str, expected: &[u8], actual: &[u8]) {
    if expected == actual {
        return;
    }
    let split = |bytes: &[u8]| {
        assert!(
            bytes.len() >= MAP_HEADER_LEN,
            "{name}: shorter than the header"
        );
        let mut payload = Vec::new();
        flate2::read::ZlibDecoder::new(&bytes[MAP_HEADER_LEN..])
            .read_to_end(&mut payload)
            .unwrap();
        (bytes[..MAP_HEADER_LEN].to_vec(), payload)
    };
    let (expected_header, expected_payload) = split(expected);
    let (actual_header, actual_payload) = split(actual);
    assert_same_bytes(&format!("{name} header"), &expected_header, &actual_header);
    assert_same_bytes(
        &format!("{name} inflated payload"),
        &expected_payload,
        &actual_payload,
    );
}

fn assert_same_bytes(what: &str, expected: &[u8], actual: &[u8]) {
    if expected == actual {
        return;
    }
    let at = expected
        .iter()
        .zip(actual)
        .position(|(a, b)| a != b)
        .unwrap_or(expected.len().min(actual.len()));
    let window = |bytes: &[u8]| {
        let start = at.saturating_sub(8);
        let end = (at + 8).min(bytes.len());
        bytes
            .get(start..end)
            .unwrap_or_default()
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    panic!(
        "wire format of {what} changed at byte {at} (golden {} bytes, now {} bytes).\n  \
         golden around it: {}\n  now around it:    {}\n\
         If intended: UPDATE_GOLDEN=1 cargo test -p protocol --test golden",
        expected.len(),
        actual.len(),
        window(expected),
        window(actual),
    );
}

fn read_golden(name: &str) -> Vec<u8> {
    std::fs::read(golden_dir().join(name)).unwrap()
}

#[test]
fn every_message_matches_its_golden_bytes() {
    // Check every file before failing, so that one run lists every change.
    let failures: Vec<String> = common::all_encoded()
        .into_iter()
        .filter_map(|(name, bytes)| {
            std::panic::catch_unwind(|| check_golden(name, &bytes))
                .err()
                .map(|e| {
                    e.downcast_ref::<String>()
                        .cloned()
                        .unwrap_or_else(|| name.to_owned())
                })
        })
        .collect();
    assert!(
        failures.is_empty(),
        "{} golden mismatches:\n{}",
        failures.len(),
        failures.join("\n\n")
    );
}

#[test]
fn no_stale_golden_files() {
    let known: Vec<&str> = common::all_encoded()
        .iter()
        .map(|(name, _)| *name)
        .collect();
    for entry in std::fs::read_dir(golden_dir()).unwrap() {
        let name = entry.unwrap().file_name().into_string().unwrap();
        assert!(
            known.contains(&name.as_str()),
            "golden file {name} belongs to no sample"
        );
    }
}

/// Bytes written by an older build of this version must still decode to the same message.
#[test]
fn golden_bytes_decode_to_the_samples() {
    fn check<M: Message + PartialEq + std::fmt::Debug>(name: &str, sample: M) {
        let decoded: M = decode(&read_golden(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(decoded, sample, "{name}");
    }
    check("robot_pose.json", common::robot_pose());
    check("probe_request.json", common::probe_request());
    check("probe_result.json", common::probe_result());
    check("probe_unreachable.json", common::probe_unreachable());
    check("robot_status.json", common::robot_status());
    check("path_update.json", common::path_update());
    check("path_update_no_path.json", common::path_update_no_path());
    check("goal.json", common::goal());
    check("stop_command.json", common::stop_command());
    check("probe_decision.json", common::probe_decision());
    check("operator_override.json", common::operator_override());
    check("fence.json", common::fence());
    check("base_heartbeat.json", common::base_heartbeat());

    // The map is quantised, so it comes back within each layer's declared precision.
    let sample = common::local_map();
    let decoded: LocalMap = decode(&read_golden("local_map.bin")).unwrap();
    for (a, b) in sample.layers.iter().zip(&decoded.layers) {
        assert_eq!(a.name, b.name);
        assert_eq!(a.quantisation, b.quantisation);
        common::assert_layer_close(
            &a.name,
            &a.values,
            &b.values,
            common::promised(a.quantisation),
        );
    }
    assert_eq!(decoded.layers.len(), sample.layers.len());
    assert_eq!(
        LocalMap {
            layers: vec![],
            ..decoded
        },
        LocalMap {
            layers: vec![],
            ..sample
        },
        "map header fields"
    );
}

/// `docs/decode_map.py`, the reference reader for Python clients, must read the golden map the
/// way Rust does. A machine without Python fails it (it is never skipped).
#[test]
fn python_reader_agrees() {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/decode_map.py");
    // The reader needs only Python's standard library; scripts/test.sh sets TERRAPROBE_PYTHON
    // to the interpreter it installs. A machine without Python fails this test, not skips it.
    let python = std::env::var_os("TERRAPROBE_PYTHON").unwrap_or_else(|| "python3".into());
    let output = std::process::Command::new(&python)
        .arg(&script)
        .arg(golden_dir().join("local_map.bin"))
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "cannot run {} (set TERRAPROBE_PYTHON, or run scripts/test.sh, which installs \
                 one): {e}",
                python.to_string_lossy()
            )
        });
    assert!(
        output.status.success(),
        "decode_map.py failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let printed: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    let decoded: LocalMap = decode(&read_golden("local_map.bin")).unwrap();
    assert_eq!(printed["header"]["width"], decoded.width);
    assert_eq!(printed["header"]["height"], decoded.height);
    assert_eq!(printed["header"]["seq"], decoded.seq);
    assert_eq!(printed["header"]["origin_x_m"], decoded.origin_x_m);
    for layer in &decoded.layers {
        let values = printed["layers"][&layer.name].as_array().unwrap();
        assert_eq!(values.len(), layer.values.len(), "{}", layer.name);
        for (i, (py, &rust)) in values.iter().zip(&layer.values).enumerate() {
            match py.as_f64() {
                // The script prints unknown cells as null.
                None => assert!(
                    rust.is_nan(),
                    "{}[{i}]: python says unknown, rust {rust}",
                    layer.name
                ),
                Some(py) => {
                    let rust = f64::from(rust);
                    assert!(
                        (py - rust).abs() <= 1e-6 * rust.abs().max(1e-30),
                        "{}[{i}]: python {py}, rust {rust}",
                        layer.name
                    );
                }
            }
        }
    }
}
