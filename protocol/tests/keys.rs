//! Key expressions: the exact strings, builder/parser round trips, and bad keys.

// Test code: a panic is how a test reports failure, helpers included (clippy's
// `allow-unwrap-in-tests` covers only `#[test]` functions).
#![allow(clippy::unwrap_used)]

use protocol::keys::Direction;
use protocol::*;

fn spot() -> RobotId {
    RobotId::new("spot-1").unwrap()
}

#[test]
fn robot_keys_are_these_strings() {
    let expected = [
        (Topic::Pose, "terraprobe/v1/robot/spot-1/pose"),
        (Topic::LocalMap, "terraprobe/v1/robot/spot-1/map/local"),
        (
            Topic::ProbeRequest,
            "terraprobe/v1/robot/spot-1/probe/request",
        ),
        (
            Topic::ProbeResult,
            "terraprobe/v1/robot/spot-1/probe/result",
        ),
        (
            Topic::ProbeUnreachable,
            "terraprobe/v1/robot/spot-1/probe/unreachable",
        ),
        (Topic::Status, "terraprobe/v1/robot/spot-1/status"),
        (Topic::Alive, "terraprobe/v1/robot/spot-1/alive"),
        (Topic::Path, "terraprobe/v1/robot/spot-1/cmd/path"),
        (Topic::Goal, "terraprobe/v1/robot/spot-1/cmd/goal"),
        (Topic::Stop, "terraprobe/v1/robot/spot-1/cmd/stop"),
        (
            Topic::ProbeDecision,
            "terraprobe/v1/robot/spot-1/cmd/probe-decision",
        ),
        (Topic::Override, "terraprobe/v1/robot/spot-1/cmd/override"),
        (Topic::Fence, "terraprobe/v1/robot/spot-1/cmd/fence"),
    ];
    assert_eq!(expected.len(), Topic::ALL.len());
    for (topic, key) in expected {
        assert_eq!(RobotKey::new(&spot(), topic).to_string(), key);
    }
    assert_eq!(BaseTopic::Heartbeat.key(), "terraprobe/v1/base/heartbeat");
    assert_eq!(BaseTopic::Alive.key(), "terraprobe/v1/base/alive");
    assert_eq!(Topic::Pose.all_robots(), "terraprobe/v1/robot/*/pose");
    assert_eq!(
        Topic::LocalMap.all_robots(),
        "terraprobe/v1/robot/*/map/local"
    );
}

#[test]
fn every_key_round_trips() {
    for id in ["a", "spot-1", "0_x", &"z".repeat(32)] {
        let id = RobotId::new(id).unwrap();
        for topic in Topic::ALL {
            let key = RobotKey::new(&id, topic);
            assert_eq!(
                parse_key(&key.to_string()),
                Ok(ParsedKey::Robot(key.clone()))
            );
            assert_eq!(ParsedKey::Robot(key.clone()).to_string(), key.to_string());
        }
    }
    for topic in BaseTopic::ALL {
        assert_eq!(parse_key(&topic.key()), Ok(ParsedKey::Base(topic)));
        assert_eq!(ParsedKey::Base(topic).to_string(), topic.key());
    }
}

#[test]
fn messages_know_their_keys() {
    assert_eq!(
        RobotKey::for_message::<RobotPose>(&spot()).to_string(),
        "terraprobe/v1/robot/spot-1/pose"
    );
    assert_eq!(
        RobotKey::for_message::<ProbeDecision>(&spot()).to_string(),
        "terraprobe/v1/robot/spot-1/cmd/probe-decision"
    );
    assert_eq!(
        BaseHeartbeat::BASE_TOPIC.key(),
        "terraprobe/v1/base/heartbeat"
    );
    assert_eq!(LocalMap::ENCODING, Encoding::MapBinary);
    assert_eq!(RobotPose::ENCODING, Encoding::Json);
    assert_eq!(PathUpdate::TYPE_NAME, "path_update");
    assert_eq!(Fence::TYPE_NAME, "fence");
    assert_eq!(ProbeUnreachable::TYPE_NAME, "probe_unreachable");
    assert_eq!(
        RobotKey::for_message::<Fence>(&spot()).to_string(),
        "terraprobe/v1/robot/spot-1/cmd/fence"
    );
    assert_eq!(
        RobotKey::for_message::<ProbeUnreachable>(&spot()).to_string(),
        "terraprobe/v1/robot/spot-1/probe/unreachable"
    );
    assert_eq!(Topic::Path.direction(), Direction::BaseToRobot);
    assert_eq!(Topic::ProbeResult.direction(), Direction::RobotToBase);
    assert_eq!(Topic::Fence.direction(), Direction::BaseToRobot);
    assert_eq!(Topic::ProbeUnreachable.direction(), Direction::RobotToBase);
    assert_eq!(Topic::Alive.encoding(), None);
}

#[test]
fn bad_keys_are_errors() {
    let check = |key: &str, expected: fn(&KeyError) -> bool| {
        let err = parse_key(key).unwrap_err();
        assert!(expected(&err), "{key}: {err}");
    };
    check("", |e| matches!(e, KeyError::NotTerraprobe { .. }));
    check("other/v1/robot/a/pose", |e| {
        matches!(e, KeyError::NotTerraprobe { .. })
    });
    check(
        "terraprobe/v2/robot/a/pose",
        |e| matches!(e, KeyError::WrongVersion { found, .. } if found == "v2"),
    );
    check("terraprobe/v1", |e| {
        matches!(e, KeyError::UnknownScope { .. })
    });
    check("terraprobe/v1/robots/a/pose", |e| {
        matches!(e, KeyError::UnknownScope { .. })
    });
    check("terraprobe/v1/robot/*/pose", |e| {
        matches!(e, KeyError::BadRobotId { .. })
    });
    check("terraprobe/v1/robot/Spot/pose", |e| {
        matches!(e, KeyError::BadRobotId { .. })
    });
    check("terraprobe/v1/robot//pose", |e| {
        matches!(e, KeyError::BadRobotId { .. })
    });
    check("terraprobe/v1/robot/a", |e| {
        matches!(e, KeyError::UnknownTopic { .. })
    });
    check("terraprobe/v1/robot/a/map", |e| {
        matches!(e, KeyError::UnknownTopic { .. })
    });
    check("terraprobe/v1/robot/a/pose/", |e| {
        matches!(e, KeyError::UnknownTopic { .. })
    });
    check("terraprobe/v1/robot/a/cmd/**", |e| {
        matches!(e, KeyError::UnknownTopic { .. })
    });
    check("terraprobe/v1/base/heartbeat/x", |e| {
        matches!(e, KeyError::UnknownTopic { .. })
    });
}
