//! `--live`: the real `isfm` binary serves a Foxglove WebSocket that a
//! real WebSocket client (tokio-tungstenite, speaking ws-protocol v1)
//! connects to; what it receives on the pose channel is the run's
//! `trajectory.tum`, stamp for stamp. Every wait is on an event (a log
//! line, a frame, the process's exit) with a timeout.

mod common;

use common::simulate;
use futures_util::{SinkExt, StreamExt};
use isfm_live::protocol::parse_message_data;
use std::collections::HashMap;
use std::io::BufRead;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;
use tokio_tungstenite::tungstenite::Message;

/// The longest any one wait may take (a debug build on two busy cores).
const T: Duration = Duration::from_secs(120);

async fn within<F: std::future::Future>(what: &str, f: F) -> F::Output {
    tokio::time::timeout(T, f)
        .await
        .unwrap_or_else(|_| panic!("timed out after {T:?} waiting for {what}"))
}

/// `isfm <args>` with its log on a channel, line by line, and the child
/// killed when dropped.
struct Running {
    child: Child,
    lines: mpsc::Receiver<String>,
    log: Vec<String>,
}

impl Running {
    fn start(args: &[&str]) -> Running {
        let mut child = Command::new(env!("CARGO_BIN_EXE_isfm"))
            .args(args)
            .env("RUST_LOG", "info,zenoh=warn")
            .env("NO_COLOR", "1")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("isfm starts");
        let stderr = child.stderr.take().expect("piped stderr");
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(stderr)
                .lines()
                .map_while(Result::ok)
            {
                if tx.send(line).is_err() {
                    return;
                }
            }
        });
        Running {
            child,
            lines,
            log: Vec::new(),
        }
    }

    /// The address in the "live view on ws://ADDR" line.
    fn live_addr(&mut self) -> String {
        loop {
            let line = self
                .lines
                .recv_timeout(T)
                .unwrap_or_else(|_| panic!("no live view line; log:\n{}", self.log.join("\n")));
            self.log.push(line.clone());
            if let Some(rest) = line.split("live view on ws://").nth(1) {
                return rest
                    .split_whitespace()
                    .next()
                    .expect("an address")
                    .to_owned();
            }
        }
    }

    /// Waits for the exit and fails with the log unless it succeeded.
    async fn succeeds(mut self) {
        let mut child = std::mem::replace(&mut self.child, dummy_child());
        let status = within(
            "isfm to exit",
            tokio::task::spawn_blocking(move || child.wait()),
        )
        .await
        .expect("wait task")
        .expect("wait");
        self.log.extend(self.lines.try_iter());
        assert!(status.success(), "isfm failed:\n{}", self.log.join("\n"));
    }
}

/// A finished process to put in the place of the one waited for.
fn dummy_child() -> Child {
    let mut c = Command::new("true").spawn().expect("true runs");
    let _ = c.wait();
    c
}

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

async fn connect(addr: &str) -> Ws {
    let addr = addr.parse().expect("an IP:PORT in the log line");
    let req = isfm_live::server::client_request(addr).expect("request");
    let (ws, _) = within("the handshake", tokio_tungstenite::connect_async(req))
        .await
        .expect("the live view accepts a Foxglove client");
    ws
}

async fn next_json(ws: &mut Ws) -> serde_json::Value {
    match within("a text frame", ws.next()).await {
        Some(Ok(Message::Text(t))) => serde_json::from_str(t.as_str()).expect("JSON"),
        other => panic!("expected a text frame, got {other:?}"),
    }
}

/// The advertised channels by topic, each checked to be JSON with a JSON
/// schema titled as its schema name.
async fn channels(ws: &mut Ws) -> HashMap<String, serde_json::Value> {
    let info = next_json(ws).await;
    assert_eq!(info["op"], "serverInfo", "{info}");
    let adv = next_json(ws).await;
    assert_eq!(adv["op"], "advertise", "{adv}");
    let channels: HashMap<String, serde_json::Value> = adv["channels"]
        .as_array()
        .expect("channels")
        .iter()
        .map(|c| (c["topic"].as_str().expect("topic").to_owned(), c.clone()))
        .collect();
    for (topic, c) in &channels {
        assert_eq!(c["encoding"], "json", "{topic}");
        assert_eq!(c["schemaEncoding"], "jsonschema", "{topic}");
        let s: serde_json::Value =
            serde_json::from_str(c["schema"].as_str().expect("schema string"))
                .expect("JSON schema");
        assert_eq!(s["title"], c["schemaName"], "{topic}");
    }
    channels
}

/// Subscribes to `topics` (subscription ids 0, 1, … in that order) and
/// reads until the server closes: each message's subscription, stamp
/// (checked to be the frame's) and JSON.
async fn watch(
    ws: &mut Ws,
    channels: &HashMap<String, serde_json::Value>,
    topics: &[&str],
) -> Vec<(u32, i64, serde_json::Value)> {
    let subs: Vec<serde_json::Value> = topics
        .iter()
        .enumerate()
        .map(|(i, t)| {
            let c = channels
                .get(*t)
                .unwrap_or_else(|| panic!("{t} not advertised"));
            serde_json::json!({ "id": i, "channelId": c["id"] })
        })
        .collect();
    let sub = serde_json::json!({ "op": "subscribe", "subscriptions": subs });
    ws.send(Message::text(sub.to_string()))
        .await
        .expect("subscribe");
    let mut got = Vec::new();
    loop {
        match within("a frame or the close", ws.next()).await {
            Some(Ok(Message::Binary(b))) => {
                let (sub, stamp, payload) = parse_message_data(&b).expect("a message-data frame");
                assert!(
                    (sub as usize) < topics.len(),
                    "subscription {sub} never asked for"
                );
                let m: serde_json::Value = serde_json::from_slice(payload).expect("JSON message");
                // A scene update's time is its entities'.
                let ts = if m["timestamp"].is_object() {
                    &m["timestamp"]
                } else {
                    &m["entities"][0]["timestamp"]
                };
                let stamp_ns = ts["sec"].as_i64().expect("sec") * 1_000_000_000
                    + ts["nsec"].as_i64().expect("nsec");
                assert_eq!(stamp, stamp_ns as u64, "frame and message times differ");
                got.push((sub, stamp_ns, m));
            }
            Some(Ok(Message::Close(_))) | None => return got,
            Some(Ok(_)) => {}
            Some(Err(e)) => panic!("the connection failed: {e}"),
        }
    }
}

/// Checks that the poses of subscription `sub` are rows of
/// `trajectory.tum`, in order, at least half of it, to the last.
fn poses_are_the_trajectory(
    got: &[(u32, i64, serde_json::Value)],
    sub: u32,
    tum: &std::path::Path,
) {
    let tum = isfm_dataset::tum::read(tum).expect("trajectory.tum");
    let by_stamp: HashMap<i64, [f64; 3]> = tum
        .rows
        .iter()
        .map(|p| (p.stamp_ns, p.world_from_body.translation.vector.into()))
        .collect();
    let poses: Vec<(i64, [f64; 3])> = got
        .iter()
        .filter(|(s, _, _)| *s == sub)
        .map(|(_, stamp, m)| {
            assert_eq!(m["frame_id"], "isfm_world");
            let p = &m["pose"]["position"];
            (
                *stamp,
                ["x", "y", "z"].map(|k| p[k].as_f64().expect("coordinate")),
            )
        })
        .collect();
    assert!(
        poses.len() * 2 >= tum.rows.len(),
        "only {} of {} poses came live",
        poses.len(),
        tum.rows.len()
    );
    assert!(
        poses.windows(2).all(|w| w[0].0 < w[1].0),
        "poses out of order"
    );
    for (stamp, p) in &poses {
        let q = by_stamp
            .get(stamp)
            .unwrap_or_else(|| panic!("live pose at {stamp} ns is not in trajectory.tum"));
        for k in 0..3 {
            // trajectory.tum has nine decimals.
            assert!(
                (p[k] - q[k]).abs() < 1e-8,
                "at {stamp}: live {p:?}, file {q:?}"
            );
        }
    }
    // The last pose came live too: the close waited for the queue.
    assert_eq!(
        poses.last().map(|p| p.0),
        tum.rows.last().map(|p| p.stamp_ns)
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn run_live_serves_the_run_s_poses_to_a_foxglove_client() {
    let dir = tempfile::tempdir().expect("a temporary folder");
    let data = dir.path().join("sim");
    simulate(&data, "4", "3");
    let out = dir.path().join("run");
    let mut run = Running::start(&[
        "run",
        "--dataset",
        data.to_str().expect("utf-8 path"),
        "--out",
        out.to_str().expect("utf-8 path"),
        "--live",
        "127.0.0.1:0",
    ]);
    let mut ws = connect(&run.live_addr()).await;
    let channels = channels(&mut ws).await;
    for (topic, schema) in [
        ("/isfm/run/pose", "foxglove.PoseInFrame"),
        ("/isfm/run/tf", "foxglove.FrameTransform"),
        ("/isfm/run/trajectory", "foxglove.SceneUpdate"),
        ("/isfm/run/covariance", "foxglove.SceneUpdate"),
        ("/isfm/run/points", "foxglove.PointCloud"),
        ("/isfm/run/calibration", "isfm.CalibrationConvergence"),
        ("/isfm/run/groundtruth/pose", "foxglove.PoseInFrame"),
    ] {
        let c = channels
            .get(topic)
            .unwrap_or_else(|| panic!("{topic} not advertised"));
        assert_eq!(c["schemaName"], schema, "{topic}");
    }
    let got = watch(
        &mut ws,
        &channels,
        &[
            "/isfm/run/pose",
            "/isfm/run/calibration",
            "/isfm/run/points",
        ],
    )
    .await;
    run.succeeds().await;
    poses_are_the_trajectory(&got, 0, &out.join("trajectory.tum"));
    let calib: Vec<_> = got.iter().filter(|g| g.0 == 1).collect();
    assert!(!calib.is_empty(), "no calibration message");
    for (_, _, m) in &calib {
        let cam = &m["cameras"][0];
        assert!(cam["rotation_error_deg"].as_f64().is_some(), "{m}");
        assert!(cam["rotation_sigma_deg"].as_f64().is_some(), "{m}");
    }
    let points = got.iter().filter(|g| g.0 == 2).count();
    assert!(points > 0, "no point cloud");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn demo_live_serves_the_poses_and_the_validator_s_metrics() {
    let dir = tempfile::tempdir().expect("a temporary folder");
    let out = dir.path().join("demo");
    let mut demo = Running::start(&[
        "demo",
        "--duration",
        "4",
        "--quiet",
        "--out",
        out.to_str().expect("utf-8 path"),
        "--live",
        "127.0.0.1:0",
    ]);
    let mut ws = connect(&demo.live_addr()).await;
    let channels = channels(&mut ws).await;
    let got = watch(
        &mut ws,
        &channels,
        &[
            "/isfm/demo/pose",
            "/isfm/demo/metrics",
            "/isfm/demo/covariance",
            "/isfm/demo/points",
        ],
    )
    .await;
    demo.succeeds().await;
    poses_are_the_trajectory(&got, 0, &out.join("trajectory.tum"));
    let metrics: Vec<_> = got.iter().filter(|g| g.0 == 1).collect();
    assert!(!metrics.is_empty(), "no metrics");
    assert!(
        metrics
            .iter()
            .any(|(_, _, m)| m["ate_rmse_m"].as_f64().is_some()),
        "no ATE in {metrics:?}"
    );
    let ellipsoids = got.iter().filter(|g| g.0 == 2).count();
    assert!(ellipsoids > 0, "no covariance ellipsoid");
    // The estimator's points, from the bus: a cloud of x, y, z, sigma.
    let clouds: Vec<_> = got.iter().filter(|g| g.0 == 3).collect();
    assert!(!clouds.is_empty(), "no point cloud");
    assert!(
        clouds.iter().any(|(_, _, m)| m["point_stride"] == 16
            && m["data"].as_str().is_some_and(|d| d.len() > 100)),
        "no points in {:?}",
        clouds.last()
    );
}
