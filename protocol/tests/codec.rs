//! Round trips, validation failures (one per rule family), decode errors, and robustness against
//! hostile bytes.

// Test code: a panic is how a test reports failure, helpers included (clippy's
// `allow-unwrap-in-tests` covers only `#[test]` functions).
#![allow(clippy::unwrap_used)]

mod common;

use std::io::Write;

use proptest::prelude::*;
use protocol::map::{MAP_HEADER_LEN, MapFormatError};
use protocol::*;

fn round_trip<M: Message + PartialEq + std::fmt::Debug>(message: M) {
    message
        .validate()
        .unwrap_or_else(|e| panic!("sample {} invalid: {e}", M::TYPE_NAME));
    let decoded: M = decode(&encode(&message)).unwrap_or_else(|e| panic!("{}: {e}", M::TYPE_NAME));
    assert_eq!(decoded, message);
}

#[test]
fn json_messages_round_trip_exactly() {
    round_trip(common::robot_pose());
    round_trip(common::probe_request());
    round_trip(common::probe_result());
    round_trip(common::probe_unreachable());
    round_trip(common::robot_status());
    round_trip(common::path_update());
    round_trip(common::path_update_no_path());
    round_trip(common::goal());
    round_trip(common::stop_command());
    round_trip(common::probe_decision());
    round_trip(common::operator_override());
    round_trip(common::fence());
    round_trip(common::base_heartbeat());
}

#[test]
fn envelope_is_readable() {
    let json: serde_json::Value = serde_json::from_slice(&encode(&common::goal())).unwrap();
    assert_eq!(json["v"], 1);
    assert_eq!(json["type"], "goal");
    assert_eq!(json["body"]["tolerance_m"], 0.25);
}

#[test]
fn fields_added_later_default_when_missing() {
    let minimal = br#"{"v":1,"type":"robot_status","body":{"stamp_s":1.0,"mode":"idle"}}"#;
    let status: RobotStatus = decode(minimal).unwrap();
    assert_eq!(status.mode, RobotMode::Idle);
    assert_eq!(status.path_age_s, None);
    assert!(!status.goal_reached);
    // Unknown fields from a newer sender are ignored.
    let newer = br#"{"v":1,"type":"goal","body":{"goal_id":1,"x_m":0.0,"y_m":0.0,"tolerance_m":0.1,"speed":2}}"#;
    assert!(decode::<Goal>(newer).is_ok());
    // An empty fence body is no fence: an unbounded field with no keep-out zones.
    let open = br#"{"v":1,"type":"fence","body":{}}"#;
    assert_eq!(
        decode::<Fence>(open).unwrap(),
        Fence {
            keep_in: None,
            keep_out: vec![],
        }
    );
}

fn map_round_trip(map: &LocalMap) -> LocalMap {
    map.validate().unwrap();
    let decoded: LocalMap = decode(&encode(map)).unwrap();
    assert_eq!(
        LocalMap {
            layers: vec![],
            ..decoded.clone()
        },
        LocalMap {
            layers: vec![],
            ..map.clone()
        }
    );
    assert_eq!(decoded.layers.len(), map.layers.len());
    for (a, b) in map.layers.iter().zip(&decoded.layers) {
        assert_eq!((&a.name, a.quantisation), (&b.name, b.quantisation));
        common::assert_layer_close(
            &a.name,
            &a.values,
            &b.values,
            common::promised(a.quantisation),
        );
    }
    decoded
}

#[test]
fn map_round_trips_within_each_layers_step() {
    let decoded = map_round_trip(&common::local_map());
    // Values on the step grid come back exactly, whatever else the layer holds.
    let traversability = decoded.layer("traversability").unwrap();
    assert_eq!(traversability.values[0], 1.0);
    assert_eq!(traversability.values[1], 0.0);
    // Zero variance stays zero.
    assert_eq!(decoded.layer("elevation_variance").unwrap().values[5], 0.0);
}

#[test]
fn map_is_compact() {
    // A default local map: 8 x 8 m at 0.05 m, elevation and its variance, about half unknown.
    let (width, height) = (160u32, 160u32);
    let cells = (width * height) as usize;
    let elevation: Vec<f32> = (0..cells)
        .map(|i| {
            if i % 2 == 0 {
                f32::NAN
            } else {
                0.2 * ((i % 160) as f32 / 30.0).sin()
            }
        })
        .collect();
    let variance: Vec<f32> = elevation
        .iter()
        .map(|e| if e.is_nan() { f32::NAN } else { 1e-4 + e * e })
        .collect();
    let map = LocalMap {
        seq: 1,
        stamp_s: 0.0,
        capture_pose: None,
        resolution_m: 0.05,
        origin_x_m: -4.0,
        origin_y_m: -4.0,
        width,
        height,
        layers: vec![
            MapLayer {
                name: "elevation".into(),
                quantisation: Quantisation::ELEVATION,
                values: elevation,
            },
            MapLayer {
                name: "elevation_variance".into(),
                quantisation: Quantisation::VARIANCE,
                values: variance,
            },
        ],
    };
    let bytes = encode(&map);
    // Raw f32 would be 204,800 bytes.
    assert!(bytes.len() < 40_000, "{} bytes", bytes.len());
    map_round_trip(&map);
}

#[test]
fn map_window_of_a_global_map() {
    // A window anywhere, of any shape, including one row.
    let map = LocalMap {
        seq: 0,
        stamp_s: 0.0,
        capture_pose: None,
        resolution_m: 0.1,
        origin_x_m: 1234.5,
        origin_y_m: -987.6,
        width: 4096,
        height: 1,
        layers: vec![MapLayer {
            name: "traversability".into(),
            quantisation: Quantisation::UNIT_INTERVAL,
            values: (0..4096).map(|i| (i % 1001) as f32 / 1000.0).collect(),
        }],
    };
    map_round_trip(&map);
}

#[test]
fn map_with_no_layers_and_all_unknown_layers() {
    let mut map = common::local_map();
    map.layers.clear();
    map.capture_pose = None;
    map_round_trip(&map);
    let mut map = common::local_map();
    for layer in &mut map.layers {
        layer.values.iter_mut().for_each(|v| *v = f32::NAN);
    }
    map_round_trip(&map);
}

// ---- Validation failures: one per rule family. ----

fn invalid<M: Message>(message: &M) -> ValidationError {
    let err = message.validate().expect_err("should be invalid");
    // And the receiver rejects it too, whatever the encoding made of it.
    assert!(decode::<M>(&encode(message)).is_err());
    err
}

#[test]
fn nan_pose_is_rejected() {
    let mut pose = common::robot_pose();
    pose.heading_rad = f64::NAN;
    let err = invalid(&pose);
    assert!(matches!(err, ValidationError::NotFinite { .. }), "{err}");
    assert_eq!(err.field(), "heading_rad");
}

#[test]
fn out_of_range_collapsibility_is_rejected() {
    let mut result = common::probe_result();
    result.collapsibility = 1.5;
    let err = invalid(&result);
    assert!(matches!(err, ValidationError::OutOfRange { .. }), "{err}");
    assert_eq!(err.field(), "collapsibility");
}

#[test]
fn out_of_range_force_sample_names_its_index() {
    let mut result = common::probe_result();
    result.force_samples_n[3] = 900.0;
    assert_eq!(invalid(&result).field(), "force_samples_n[3]");
    let mut result = common::probe_result();
    result.f_hard_n = 0.0;
    assert_eq!(invalid(&result).field(), "f_hard_n");
}

#[test]
fn non_positive_tolerance_is_rejected() {
    let mut goal = common::goal();
    goal.tolerance_m = 0.0;
    assert_eq!(invalid(&goal).field(), "tolerance_m");
}

#[test]
fn bad_path_is_rejected() {
    let mut path = common::path_update();
    if let Plan::Planned { waypoints, .. } = &mut path.plan {
        waypoints[2][1] = f64::INFINITY;
    }
    assert_eq!(invalid(&path).field(), "plan.waypoints[2]");
    let mut path = common::path_update();
    path.plan = Plan::Planned {
        waypoints: vec![],
        cost: 0.0,
        length_m: 0.0,
    };
    assert_eq!(invalid(&path).field(), "plan.waypoints");
    let mut path = common::path_update();
    path.plan = Plan::Planned {
        waypoints: vec![[0.0, 0.0]; 20_000],
        cost: 0.0,
        length_m: 0.0,
    };
    assert!(matches!(invalid(&path), ValidationError::TooLong { .. }));
}

#[test]
fn bad_fences_are_rejected() {
    let check = |edit: &dyn Fn(&mut Fence), field: &str| {
        let mut fence = common::fence();
        edit(&mut fence);
        assert_eq!(invalid(&fence).field(), field);
    };
    check(&|f| f.keep_in = Some([[0.0, 0.0], [0.0, 1.0]]), "keep_in");
    check(&|f| f.keep_in = Some([[0.0, 2.0], [1.0, 1.0]]), "keep_in");
    check(
        &|f| f.keep_in = Some([[0.0, 0.0], [f64::NAN, 1.0]]),
        "keep_in[1][0]",
    );
    check(
        &|f| f.keep_in = Some([[0.0, -2e7], [1.0, 1.0]]),
        "keep_in[0][1]",
    );
    check(&|f| f.keep_out[1].truncate(2), "keep_out[1]");
    check(&|f| f.keep_out[0].clear(), "keep_out[0]");
    check(&|f| f.keep_out[1][3][1] = f64::INFINITY, "keep_out[1][3]");
    check(&|f| f.keep_out[0] = vec![[0.0, 0.0]; 1025], "keep_out[0]");
    let mut fence = common::fence();
    fence.keep_out = vec![fence.keep_out[0].clone(); 65];
    let err = invalid(&fence);
    assert!(matches!(err, ValidationError::TooLong { .. }), "{err}");
    assert_eq!(err.field(), "keep_out");
    // The limits themselves are fine.
    let mut fence = common::fence();
    fence.keep_out = vec![vec![[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]; 64];
    fence.validate().unwrap();
}

#[test]
fn bad_probe_unreachable_is_rejected() {
    let mut message = common::probe_unreachable();
    message.target_y_m = f64::NAN;
    assert_eq!(invalid(&message).field(), "target_y_m");
    let mut message = common::probe_unreachable();
    message.reason = "x".repeat(300);
    assert_eq!(invalid(&message).field(), "reason");
    let mut message = common::probe_unreachable();
    message.stamp_s = -1.0;
    assert_eq!(invalid(&message).field(), "stamp_s");
}

#[test]
fn oversized_text_and_names_are_rejected() {
    let mut stop = common::stop_command();
    stop.reason = "x".repeat(1000);
    assert!(matches!(invalid(&stop), ValidationError::TooLong { .. }));
    let mut over = common::operator_override();
    over.operator = String::new();
    assert_eq!(invalid(&over).field(), "operator");
    let mut status = common::robot_status();
    status.reason = "bell\u{7}".into();
    assert_eq!(invalid(&status).field(), "reason");
}

#[test]
fn bad_maps_are_rejected() {
    let check = |edit: &dyn Fn(&mut LocalMap), field: &str| {
        let mut map = common::local_map();
        edit(&mut map);
        assert_eq!(invalid(&map).field(), field);
    };
    // Oversized: more than 4096 cells a side.
    check(&|m| m.width = 5000, "width");
    check(&|m| m.height = 0, "height");
    check(
        &|m| m.layers[1].values.pop().map(drop).unwrap_or(()),
        "layers[1].values",
    );
    check(
        &|m| m.layers[0].values[2] = f32::INFINITY,
        "layers[0].values[2]",
    );
    check(&|m| m.layers[1].values[2] = -1.0, "layers[1].values[2]");
    check(&|m| m.layers[2].name = "elevation".into(), "layers[2].name");
    check(&|m| m.layers[0].name = "has space".into(), "layers[0].name");
    check(
        &|m| m.layers[0].quantisation = Quantisation::Linear { step: 0.0 },
        "layers[0].quantisation.step",
    );
    check(&|m| m.resolution_m = -0.05, "resolution_m");
    check(
        &|m| {
            let layer = m.layers[0].clone();
            m.layers = (0..33)
                .map(|i| MapLayer {
                    name: format!("l{i}"),
                    ..layer.clone()
                })
                .collect();
        },
        "layers",
    );
}

#[test]
fn oversized_map_header_is_rejected_before_allocating() {
    let mut bytes = encode(&common::local_map());
    // Claim 4096 x 4096 cells with 32 layers: 2^29 values, far past the limit.
    bytes[48..52].copy_from_slice(&4096u32.to_le_bytes());
    bytes[52..56].copy_from_slice(&4096u32.to_le_bytes());
    bytes[88..90].copy_from_slice(&32u16.to_le_bytes());
    let err = decode::<LocalMap>(&bytes).unwrap_err();
    assert!(
        matches!(err, DecodeError::Map(MapFormatError::TooManyValues { .. })),
        "{err}"
    );
    bytes[48..52].copy_from_slice(&100_000u32.to_le_bytes());
    let err = decode::<LocalMap>(&bytes).unwrap_err();
    assert!(
        matches!(err, DecodeError::Map(MapFormatError::Dimensions { .. })),
        "{err}"
    );
}

// ---- Decode errors. ----

#[test]
fn wrong_version_is_reported_as_such() {
    let json =
        br#"{"v":2,"type":"goal","body":{"goal_id":1,"x_m":0.0,"y_m":0.0,"tolerance_m":0.1}}"#;
    let err = decode::<Goal>(json).unwrap_err();
    assert!(
        matches!(err, DecodeError::Version { found: 2, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("protocol version 2"), "{err}");

    let mut bytes = encode(&common::local_map());
    bytes[4..6].copy_from_slice(&7u16.to_le_bytes());
    let err = decode::<LocalMap>(&bytes).unwrap_err();
    assert!(
        matches!(err, DecodeError::Version { found: 7, .. }),
        "{err}"
    );
}

#[test]
fn wrong_type_is_reported_as_such() {
    let err = decode::<RobotPose>(&encode(&common::goal())).unwrap_err();
    match err {
        DecodeError::WrongType { expected, found } => {
            assert_eq!((expected, found.as_str()), ("robot_pose", "goal"));
        }
        other => panic!("{other}"),
    }
    // A map where JSON is expected, and JSON where a map is expected.
    assert!(matches!(
        decode::<Goal>(&encode(&common::local_map())),
        Err(DecodeError::Envelope { .. })
    ));
    assert!(matches!(
        decode::<LocalMap>(&encode(&common::goal())),
        Err(DecodeError::Map(MapFormatError::BadMagic { .. }))
    ));
}

#[test]
fn malformed_json_is_an_error() {
    for bad in [
        &b""[..],
        b"{",
        b"null",
        br#"{"v":1,"type":"goal"}"#,
        br#"{"v":1,"type":"goal","body":{}}"#,
    ] {
        assert!(
            decode::<Goal>(bad).is_err(),
            "{}",
            String::from_utf8_lossy(bad)
        );
    }
    let huge = vec![b' '; protocol::codec::MAX_JSON_BYTES + 1];
    assert!(matches!(
        decode::<Goal>(&huge),
        Err(DecodeError::TooLarge { .. })
    ));
}

#[test]
fn truncated_map_is_an_error() {
    let bytes = encode(&common::local_map());
    for len in [
        0,
        3,
        10,
        MAP_HEADER_LEN - 1,
        MAP_HEADER_LEN,
        MAP_HEADER_LEN + 5,
        bytes.len() - 1,
    ] {
        let err = decode::<LocalMap>(&bytes[..len]).unwrap_err();
        assert!(matches!(err, DecodeError::Map(_)), "len {len}: {err}");
    }
}

#[test]
fn bad_zlib_is_an_error() {
    let mut bytes = encode(&common::local_map());
    // Corrupt the deflate data (past zlib's two-byte header).
    bytes[MAP_HEADER_LEN + 4] ^= 0xff;
    bytes[MAP_HEADER_LEN + 5] ^= 0xff;
    assert!(matches!(
        decode::<LocalMap>(&bytes),
        Err(DecodeError::Map(_))
    ));
    // Corrupt only the Adler-32 checksum at the end.
    let mut bytes = encode(&common::local_map());
    let last = bytes.len() - 1;
    bytes[last] ^= 0x01;
    let err = decode::<LocalMap>(&bytes).unwrap_err();
    assert!(
        matches!(err, DecodeError::Map(MapFormatError::Zlib(_))),
        "{err}"
    );
}

#[test]
fn trailing_bytes_are_an_error() {
    let mut bytes = encode(&common::local_map());
    bytes.push(0);
    let err = decode::<LocalMap>(&bytes).unwrap_err();
    assert!(
        matches!(
            err,
            DecodeError::Map(MapFormatError::TrailingBytes { count: 1 })
        ),
        "{err}"
    );
}

/// Re-packs a map with a payload of our choosing, to reach the checks behind the zlib layer.
fn with_payload(payload: &[u8], declared_len: u32) -> Vec<u8> {
    let mut bytes = encode(&common::local_map())[..MAP_HEADER_LEN].to_vec();
    bytes[92..96].copy_from_slice(&declared_len.to_le_bytes());
    let mut encoder = flate2::write::ZlibEncoder::new(bytes, flate2::Compression::best());
    encoder.write_all(payload).unwrap();
    encoder.finish().unwrap()
}

#[test]
fn zip_bomb_is_cut_off_at_the_declared_length() {
    // The header declares a legitimate length; the stream inflates to far more.
    let cells = 24;
    let declared = 4 * (1 + 1 + 22 + cells);
    let bomb = with_payload(&vec![0u8; 64 << 20], declared as u32);
    assert!(bomb.len() < 200_000);
    let err = decode::<LocalMap>(&bomb).unwrap_err();
    assert!(
        matches!(err, DecodeError::Map(MapFormatError::PayloadTooLong { .. })),
        "{err}"
    );
}

#[test]
fn payload_length_must_fit_the_header() {
    let err = decode::<LocalMap>(&with_payload(b"", 0)).unwrap_err();
    assert!(
        matches!(err, DecodeError::Map(MapFormatError::PayloadLength { .. })),
        "{err}"
    );
    let err = decode::<LocalMap>(&with_payload(b"", u32::MAX)).unwrap_err();
    assert!(
        matches!(err, DecodeError::Map(MapFormatError::PayloadLength { .. })),
        "{err}"
    );
}

// ---- Robustness: no input makes a decoder panic. ----

fn decode_all(bytes: &[u8]) {
    let _ = decode::<RobotPose>(bytes);
    let _ = decode::<ProbeRequest>(bytes);
    let _ = decode::<ProbeResult>(bytes);
    let _ = decode::<ProbeUnreachable>(bytes);
    let _ = decode::<RobotStatus>(bytes);
    let _ = decode::<PathUpdate>(bytes);
    let _ = decode::<Goal>(bytes);
    let _ = decode::<StopCommand>(bytes);
    let _ = decode::<ProbeDecision>(bytes);
    let _ = decode::<OperatorOverride>(bytes);
    let _ = decode::<Fence>(bytes);
    let _ = decode::<BaseHeartbeat>(bytes);
    let _ = decode::<LocalMap>(bytes);
}

/// `TERRAPROBE_FUZZ_CASES=N` runs the decoder fuzzing longer (default 512 cases per property),
/// e.g. `TERRAPROBE_FUZZ_CASES=100000 cargo test -p protocol --test codec --release`.
fn fuzz_cases() -> u32 {
    std::env::var("TERRAPROBE_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(512)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: fuzz_cases(), ..ProptestConfig::default() })]

    /// The map file decoder (`.npz`): random bytes, and real files with bytes changed.
    #[test]
    fn map_files_never_panic(
        bytes in proptest::collection::vec(any::<u8>(), 0..512),
        edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
        cut in any::<prop::sample::Index>(),
    ) {
        let _ = protocol::mapfile::MapFile::from_npz(&bytes);
        let file = protocol::mapfile::MapFile {
            resolution_m: 0.1,
            width: 6,
            height: 4,
            origin_x_m: 0.0,
            origin_y_m: 0.0,
            layers: vec![("traversability".into(), vec![0.5; 24])],
            extra: serde_json::Map::new(),
        };
        let mut npz = file.to_npz().unwrap();
        for (at, value) in edits {
            let i = at.index(npz.len());
            npz[i] = value;
        }
        let _ = protocol::mapfile::MapFile::from_npz(&npz);
        npz.truncate(cut.index(npz.len() + 1));
        let _ = protocol::mapfile::MapFile::from_npz(&npz);
    }

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        decode_all(&bytes);
    }

    /// Random bytes rarely get past the magic; flipping bytes of real messages reaches every
    /// check behind it.
    #[test]
    fn mutated_messages_never_panic(
        which in 0usize..14,
        edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
        cut in any::<prop::sample::Index>(),
        truncate in any::<bool>(),
    ) {
        let mut bytes = common::all_encoded().swap_remove(which).1;
        for (at, value) in edits {
            let i = at.index(bytes.len());
            bytes[i] = value;
        }
        if truncate {
            bytes.truncate(cut.index(bytes.len() + 1));
        }
        decode_all(&bytes);
    }

    /// Mutations inside the compressed payload: inflate, edit, deflate again.
    #[test]
    fn mutated_map_payloads_never_panic(
        edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
    ) {
        let bytes = encode(&common::local_map());
        let mut payload = Vec::new();
        std::io::Read::read_to_end(
            &mut flate2::read::ZlibDecoder::new(&bytes[MAP_HEADER_LEN..]),
            &mut payload,
        ).unwrap();
        for (at, value) in edits {
            let i = at.index(payload.len());
            payload[i] = value;
        }
        let _ = decode::<LocalMap>(&with_payload(&payload, payload.len() as u32));
    }

    #[test]
    fn random_maps_round_trip(
        width in 1u32..20,
        height in 1u32..20,
        seed in any::<u64>(),
        scale in prop::sample::select(vec![1e-3f32, 1.0, 1e3]),
    ) {
        let cells = (width * height) as usize;
        // A small deterministic generator, so that the values follow `seed` without another crate.
        let mut state = seed | 1;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut values = |nonneg: bool| -> Vec<f32> {
            (0..cells)
                .map(|_| {
                    let r = next();
                    if r < 0.1 { f32::NAN } else if r < 0.15 { 0.0 } else {
                        let v = (next() * 2.0 - if nonneg { 0.0 } else { 1.0 }) as f32 * scale;
                        if nonneg { v * v } else { v }
                    }
                })
                .collect()
        };
        let map = LocalMap {
            seq: seed,
            stamp_s: 1.0,
            capture_pose: None,
            resolution_m: 0.05,
            origin_x_m: 0.0,
            origin_y_m: 0.0,
            width,
            height,
            layers: vec![
                MapLayer { name: "a".into(), quantisation: Quantisation::ELEVATION, values: values(false) },
                MapLayer { name: "b".into(), quantisation: Quantisation::VARIANCE, values: values(true) },
                MapLayer { name: "c".into(), quantisation: Quantisation::Raw, values: values(false) },
                MapLayer { name: "d".into(), quantisation: Quantisation::Linear { step: 0.25 }, values: values(false) },
            ],
        };
        map_round_trip(&map);
    }
}
