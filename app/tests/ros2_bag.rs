//! ROS 2 bags in, checked against a reference that knows nothing of isfm:
//! `tests/scripts/euroc_to_ros2bag.py` writes the EuRoC micro set as a
//! ROS 2 bag (MCAP, CDR) with the `rosbags` package's writer and CDR
//! serialiser, and `isfm run` on that bag must give the trajectory it
//! gives on the EuRoC folder with the same calibration. Skips, saying so,
//! without the data (`ISFM_DATA`) or without a Python that has `rosbags`
//! (`.ci/install-deps`).

mod common;

use common::{isfm, python_with, real_data, text};
use std::path::{Path, PathBuf};
use std::process::Command;

const MICRO: &str = "euroc-v101-micro";

/// The data and the Python, or `None` with the reason printed.
fn setup(test: &str) -> Option<(PathBuf, PathBuf)> {
    let data = real_data(MICRO, test)?;
    let Some(python) = python_with("rosbags, PIL") else {
        eprintln!(
            "SKIPPED {test}: no Python with `rosbags` (run .ci/install-deps, or set ISFM_PYTHON \
             to a python that has `pip install rosbags pillow`)"
        );
        return None;
    };
    Some((data, python))
}

/// The reference writer's bag of `data` at `out`, with the script's
/// `extra` flags.
fn write_bag(python: &Path, data: &Path, out: &Path, extra: &[&str]) {
    let script =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/scripts/euroc_to_ros2bag.py");
    let o = Command::new(python)
        .arg(script)
        .arg("--dataset")
        .arg(data)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .expect("python runs");
    assert!(o.status.success(), "the bag writer: {}", text(&o.stderr));
}

/// The calibration both runs take: the dataset's own cam0 and imu0
/// `sensor.yaml`, given as files, since a bag carries none.
fn calibration(data: &Path) -> Vec<String> {
    let mav0 = data.join("mav0");
    vec![
        "--camchain".into(),
        mav0.join("cam0/sensor.yaml").display().to_string(),
        "--imu".into(),
        mav0.join("imu0/sensor.yaml").display().to_string(),
    ]
}

/// `isfm run` on `input` into `out` with `extra` flags.
fn run(input: &Path, out: &Path, extra: &[String]) -> std::process::Output {
    let mut args: Vec<String> = vec![
        "run".into(),
        "--dataset".into(),
        input.display().to_string(),
        "--out".into(),
        out.display().to_string(),
    ];
    args.extend_from_slice(extra);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    isfm(&args)
}

/// A run's trajectory.tum rows: stamp, position.
fn trajectory(out: &Path) -> Vec<(i64, [f64; 3])> {
    isfm_dataset::tum::read(&out.join("trajectory.tum"))
        .expect("trajectory.tum")
        .rows
        .iter()
        .map(|r| {
            let t = r.world_from_body.translation.vector;
            (r.stamp_ns, [t.x, t.y, t.z])
        })
        .collect()
}

/// The data rows of a run's states.csv.
fn states(out: &Path) -> usize {
    std::fs::read_to_string(out.join("states.csv"))
        .expect("states.csv")
        .lines()
        .filter(|l| !l.starts_with('#') && !l.is_empty())
        .count()
}

#[test]
fn a_rosbags_bag_of_the_micro_set_runs_to_the_euroc_folder_s_trajectory() {
    let test = "a_rosbags_bag_of_the_micro_set_runs_to_the_euroc_folder_s_trajectory";
    let Some((data, python)) = setup(test) else {
        return;
    };
    let dir = tempfile::tempdir().expect("a temporary folder");
    let calib = calibration(&data);
    let euroc = dir.path().join("euroc");
    let o = run(&data, &euroc, &calib);
    assert!(o.status.success(), "the EuRoC run: {}", text(&o.stderr));
    let want = trajectory(&euroc);
    assert!(want.len() > 100, "{} poses", want.len());

    // Raw mono8 images, little endian, the whole IMU file (the folder
    // form of a bag); then PNG CompressedImages, big endian, the IMU cut
    // to the images (the .mcap file itself). Both decode to the same
    // pixels as the PNG files, so the runs must agree to the digit.
    let variants: [(&str, &[&str], &str); 2] = [
        ("raw", &[], ""),
        (
            "png",
            &["--image", "png", "--big-endian", "--imu-span", "images"],
            "png.mcap",
        ),
    ];
    for (name, flags, file) in variants {
        let bag = dir.path().join(name);
        write_bag(&python, &data, &bag, flags);
        let out = dir.path().join(format!("run-{name}"));
        let o = run(&bag.join(file), &out, &calib);
        assert!(
            o.status.success(),
            "the {name} bag run: {}",
            text(&o.stderr)
        );
        let got = trajectory(&out);
        assert_eq!(got.len(), want.len(), "{name}: poses");
        assert_eq!(states(&out), states(&euroc), "{name}: states");
        for ((tg, pg), (tw, pw)) in got.iter().zip(&want) {
            assert_eq!(tg, tw, "{name}: stamps");
            for (a, b) in pg.iter().zip(pw) {
                assert!(
                    (a - b).abs() <= 1e-9,
                    "{name} at {tg}: {pg:?} against {pw:?}"
                );
            }
        }
    }
}

#[test]
fn a_bag_s_bad_messages_are_named_and_a_bag_without_calibration_is_refused() {
    let test = "a_bag_s_bad_messages_are_named_and_a_bag_without_calibration_is_refused";
    let Some((data, python)) = setup(test) else {
        return;
    };
    let dir = tempfile::tempdir().expect("a temporary folder");
    let bag = dir.path().join("bag");
    write_bag(
        &python,
        &data,
        &bag,
        &[
            "--image",
            "png",
            "--imu-span",
            "images",
            "--truncate-imu",
            "7",
            "--truncate-imu",
            "30",
        ],
    );
    let calib = calibration(&data);

    // The two damaged messages are skipped, counted and named; the run
    // goes on with the rest.
    let o = run(&bag, &dir.path().join("run"), &calib);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let log = text(&o.stderr);
    assert!(log.contains("skipped 2 bag message(s)"), "{log}");
    assert!(
        log.contains("/imu0 message 7: byte") && log.contains("bag.mcap"),
        "{log}"
    );

    // No calibration: refused, saying which flag gives it.
    let o = run(&bag, &dir.path().join("none"), &[]);
    assert!(!o.status.success());
    assert!(
        text(&o.stderr).contains("--camchain"),
        "{}",
        text(&o.stderr)
    );

    // A topic that is not there: refused, listing those that are.
    let mut wrong = calib.clone();
    wrong.extend(["--imu-topic".into(), "/imu1".into()]);
    let o = run(&bag, &dir.path().join("wrong"), &wrong);
    assert!(!o.status.success());
    let e = text(&o.stderr);
    assert!(
        e.contains("no topic /imu1") && e.contains("/imu0 (sensor_msgs/msg/Imu)"),
        "{e}"
    );
}
