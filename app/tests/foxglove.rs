//! The demo's recording read by a reference MCAP reader that knows
//! nothing of isfm: the `mcap` Python package (Foxglove's), decoding the
//! JSON channels by their JSON schemas' names, gives back the poses of
//! `trajectory.tum`. `.ci/install-deps` makes the venv it runs in;
//! without one the test is skipped and says so.

mod common;

use common::{isfm, python_with, text};
use std::process::Command;

/// What the reference reader prints: every channel's topic, message
/// encoding, schema name and schema encoding, then each message of the
/// estimate's pose channel as `sec nsec x y z qx qy qz qw`.
const READER: &str = r#"
import json, sys
from mcap.reader import make_reader
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    summary = reader.get_summary()
    for c in summary.channels.values():
        s = summary.schemas[c.schema_id]
        print("channel", c.topic, c.message_encoding, s.name, s.encoding)
    for schema, channel, message in reader.iter_messages(topics=[sys.argv[2]]):
        d = json.loads(message.data)
        assert d["frame_id"] == "isfm_world", d
        p, q = d["pose"]["position"], d["pose"]["orientation"]
        print("pose", d["timestamp"]["sec"], d["timestamp"]["nsec"],
              p["x"], p["y"], p["z"], q["x"], q["y"], q["z"], q["w"])
"#;

#[test]
fn the_demo_recording_opens_in_foxglove_s_reader_with_the_trajectory_s_poses() {
    let Some(python) = python_with("mcap") else {
        eprintln!(
            "SKIPPED: no Python with the `mcap` package (run .ci/install-deps, or set \
             ISFM_PYTHON to a python that has `pip install mcap`)"
        );
        return;
    };
    let dir = tempfile::tempdir().expect("a temporary folder");
    let out = dir.path().join("demo");
    let demo = isfm(&[
        "demo",
        "--duration",
        "4",
        "--quiet",
        "--out",
        out.to_str().expect("utf-8 path"),
    ]);
    assert!(demo.status.success(), "{}", text(&demo.stderr));
    let script = dir.path().join("read.py");
    std::fs::write(&script, READER).expect("the reader script");
    let read = Command::new(&python)
        .arg(&script)
        .arg(out.join("recording.mcap"))
        .arg("/isfm/demo/pose")
        .output()
        .expect("python runs");
    assert!(read.status.success(), "{}", text(&read.stderr));
    let stdout = text(&read.stdout);

    // Foxglove's schemas, JSON-encoded, beside isfm's own channels.
    for want in [
        "channel /isfm/demo/pose json foxglove.PoseInFrame jsonschema",
        "channel /isfm/demo/tf json foxglove.FrameTransform jsonschema",
        "channel /isfm/demo/groundtruth/pose json foxglove.PoseInFrame jsonschema",
        "channel isfm/demo/state isfm-bincode isfm.StateEstimate isfm-bincode",
        "channel /isfm/demo/points json foxglove.PointCloud jsonschema",
        "channel isfm/demo/points isfm-bincode isfm.MapPoints isfm-bincode",
    ] {
        assert!(stdout.contains(want), "no `{want}` in:\n{stdout}");
    }

    let tum = isfm_dataset::tum::read(&out.join("trajectory.tum")).expect("trajectory.tum");
    let poses: Vec<Vec<f64>> = stdout
        .lines()
        .filter_map(|l| l.strip_prefix("pose "))
        .map(|l| l.split(' ').map(|x| x.parse().expect("a number")).collect())
        .collect();
    assert_eq!(poses.len(), tum.rows.len(), "one pose per trajectory row");
    for (p, t) in poses.iter().zip(&tum.rows) {
        let stamp_ns = p[0] as i64 * 1_000_000_000 + p[1] as i64;
        assert_eq!(stamp_ns, t.stamp_ns);
        let tr = t.world_from_body.translation.vector;
        let q = t.world_from_body.rotation;
        let want = [tr.x, tr.y, tr.z, q.i, q.j, q.k, q.w];
        for (a, b) in p[2..].iter().zip(want) {
            // trajectory.tum has nine decimals.
            assert!((a - b).abs() < 1e-8, "{p:?} against {want:?}");
        }
    }
}
