//! Starting `isfm` processes and waiting for them.

use isfm_bus::testing::free_endpoint;
use isfm_bus::{HealthCounters, TypedSubscriber, ZenohArgs};
use isfm_proto::{topics, Health, VehicleId};
use std::future::Future;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

#[path = "../support/python.rs"]
mod python;
// The latency bench includes this file too and looks for no Python.
#[allow(unused_imports)]
pub use python::python_with;

/// The IMU samples that give no state: the filter starts once gravity's
/// initial window (`[filter.gravity] initial_window_s`, 0.25 s) has
/// filled, at 200 Hz the 51st sample.
pub const WARM_UP: usize = 50;

/// The longest any single wait may take.
pub const T: Duration = Duration::from_secs(30);

/// Awaits `f` or fails the test after [`T`], naming what was awaited.
pub async fn within<F: Future>(what: &str, f: F) -> F::Output {
    match tokio::time::timeout(T, f).await {
        Ok(v) => v,
        Err(_) => panic!("timed out after {T:?} waiting for {what}"),
    }
}

/// The test binary's tests run in parallel and share the machine's two
/// cores; a test that measures behaviour at real time takes them alone,
/// since a paced run cannot keep its pace while ten others compete.
static MACHINE: tokio::sync::RwLock<()> = tokio::sync::RwLock::const_new(());

/// Held for the whole of a test that shares the machine.
pub async fn sharing_the_machine() -> tokio::sync::RwLockReadGuard<'static, ()> {
    MACHINE.read().await
}

/// Held for the whole of a test that must have the machine alone: it
/// waits for the running tests to end, and the rest wait for it.
pub async fn alone_on_the_machine() -> tokio::sync::RwLockWriteGuard<'static, ()> {
    MACHINE.write().await
}

/// The `isfm` binary under test.
pub fn isfm_bin() -> PathBuf {
    if let Some(p) = std::env::var_os("ISFM_BIN") {
        return PathBuf::from(p);
    }
    // target/<profile>/deps/integration-HASH → target/<profile>/isfm
    let exe = std::env::current_exe().expect("test binary path");
    let bin = exe
        .parent()
        .and_then(|deps| deps.parent())
        .map(|dir| dir.join("isfm"))
        .expect("target directory");
    assert!(
        bin.is_file(),
        "{} not found: run `cargo build -p isfm` (or the whole `cargo test --workspace`), or set ISFM_BIN",
        bin.display()
    );
    bin
}

/// A running `isfm` process, killed (SIGKILL) if still running when
/// dropped so that a failing test leaves nothing behind.
pub struct Service {
    // `None` once waited for.
    child: Option<Child>,
    pid: u32,
    name: String,
}

impl Service {
    /// Starts `isfm <args…>` connected to `endpoint`, as vehicle `vehicle`.
    pub fn start(name: &str, args: &[&str], endpoint: &str, vehicle: &VehicleId) -> Service {
        let session = [
            "--no-multicast-scouting",
            "--connect",
            endpoint,
            "--vehicle",
            vehicle.as_str(),
        ];
        Service::spawn(name, &[args, &session[..]].concat())
    }

    /// Starts `isfm <args…>` with exactly these arguments.
    pub fn spawn(name: &str, args: &[&str]) -> Service {
        Service::spawn_command(name, Command::new(isfm_bin()).args(args))
    }

    /// Starts `isfm <args…>` inside the network namespace `netns` (`ip
    /// netns exec` execs it, so the process is isfm's own).
    pub fn spawn_in_netns(netns: &str, name: &str, args: &[&str]) -> Service {
        let mut cmd = Command::new("ip");
        cmd.args(["netns", "exec", netns])
            .arg(isfm_bin())
            .args(args);
        Service::spawn_command(name, &mut cmd)
    }

    fn spawn_command(name: &str, cmd: &mut Command) -> Service {
        let child = cmd
            // Quiet unless asked: the children's stderr is not captured by
            // the test harness. ISFM_TEST_LOG=info shows what they do.
            .env(
                "RUST_LOG",
                std::env::var("ISFM_TEST_LOG").unwrap_or_else(|_| "warn,zenoh=error".to_owned()),
            )
            .stdin(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start isfm {name}: {e}"));
        Service {
            pid: child.id(),
            child: Some(child),
            name: name.to_owned(),
        }
    }

    /// Sends a signal with the `kill` command (no libc in this crate).
    pub fn signal(&self, sig: &str) {
        let status = Command::new("kill")
            .args([sig, &self.pid.to_string()])
            .status()
            .expect("kill command");
        assert!(status.success(), "kill {sig} {} failed", self.name);
    }

    /// Waits for the process to end, at most [`T`].
    pub async fn wait(&mut self) -> std::process::ExitStatus {
        let mut child = self.child.take().expect("waited for twice");
        let what = format!("{} to exit", self.name);
        within(&what, tokio::task::spawn_blocking(move || child.wait()))
            .await
            .expect("wait task")
            .expect("wait for child")
    }
}

impl Drop for Service {
    fn drop(&mut self) {
        if let Some(child) = &mut self.child {
            if let Ok(None) = child.try_wait() {
                let _ = child.kill();
                let _ = child.wait();
            }
        }
    }
}

/// The test's own peer session, listening on a fresh loopback endpoint
/// that the services connect to.
pub async fn test_session() -> (zenoh::Session, String) {
    let ep = free_endpoint().expect("free port");
    let session = within(
        "test session",
        isfm_bus::open(&ZenohArgs::loopback_peer(std::slice::from_ref(&ep), &[])),
    )
    .await
    .expect("open test session");
    (session, ep)
}

/// A subscriber to `service`'s health on `vehicle`.
pub async fn health_of(
    session: &zenoh::Session,
    vehicle: &VehicleId,
    service: &str,
) -> TypedSubscriber<Health> {
    TypedSubscriber::new(
        session,
        topics::health(vehicle, service),
        &HealthCounters::new("test"),
    )
    .await
    .expect("health subscriber")
}

/// Waits for a health message for which `done` holds, and returns it.
pub async fn health_until(
    sub: &mut TypedSubscriber<Health>,
    what: &str,
    done: impl Fn(&Health) -> bool,
) -> Health {
    within(what, async {
        loop {
            let h = sub.recv().await.expect("session open").payload;
            if done(&h) {
                return h;
            }
        }
    })
    .await
}

/// The count of `cause` in a health list (0 when absent).
pub fn count(list: &[isfm_proto::CauseCount], cause: &str) -> u64 {
    list.iter()
        .find(|c| c.cause == cause)
        .map(|c| c.count)
        .unwrap_or(0)
}

/// A unique vehicle name per test, so parallel tests never hear each other.
pub fn vehicle(test: &str) -> VehicleId {
    VehicleId::new(&format!("{test}-{}", std::process::id())).expect("vehicle name")
}

/// Writes a simulated dataset (for the estimator's calibration) with the
/// seed and duration the publishing run will use.
pub async fn write_dataset(dir: &Path, duration: &str, seed: &str) {
    let mut cmd = Command::new(isfm_bin());
    cmd.args(["sim", "--quiet", "--duration", duration, "--seed", seed])
        .arg("--out")
        .arg(dir);
    let status = within(
        "isfm sim --out",
        tokio::task::spawn_blocking(move || cmd.status()),
    )
    .await
    .expect("join")
    .expect("run isfm sim");
    assert!(status.success(), "isfm sim --out failed");
}

/// Starts the estimator on `dataset` and waits until it listens.
pub async fn start_estimator(
    session: &zenoh::Session,
    ep: &str,
    v: &VehicleId,
    dataset: &Path,
) -> Service {
    start_estimator_with(session, ep, v, dataset, &[]).await
}

/// As [`start_estimator`], with more arguments.
pub async fn start_estimator_with(
    session: &zenoh::Session,
    ep: &str,
    v: &VehicleId,
    dataset: &Path,
    more: &[&str],
) -> Service {
    let mut health = health_of(session, v, "estimator").await;
    let ds = dataset.to_str().expect("utf-8 temp path");
    let args = [&["estimator", "--dataset", ds][..], more].concat();
    let est = Service::start("estimator", &args, ep, v);
    health_until(&mut health, "the estimator's first health", |_| true).await;
    est
}

/// Starts a logger writing `file` and waits for its first health message,
/// which it sends once it is subscribed.
pub async fn start_logger(
    session: &zenoh::Session,
    endpoint: &str,
    v: &isfm_proto::VehicleId,
    file: &std::path::Path,
) -> (Service, isfm_bus::TypedSubscriber<Health>) {
    let mut health = health_of(session, v, "logger").await;
    let file = file.to_str().expect("utf-8 temp path");
    let logger = Service::start("logger", &["logger", "--output", file], endpoint, v);
    health_until(&mut health, "the logger's first health", |_| true).await;
    (logger, health)
}

/// Starts `isfm sim --publish` of `duration` s with `seed`, plus `extra`
/// arguments; it waits (up to 20 s) for a subscriber before it publishes.
pub fn publish_sim(
    ep: &str,
    v: &isfm_proto::VehicleId,
    duration: &str,
    seed: &str,
    extra: &[&str],
) -> Service {
    let base = [
        "sim",
        "--quiet",
        "--duration",
        duration,
        "--seed",
        seed,
        "--publish",
    ];
    let args = [&base[..], extra, &["--wait-for-subscriber", "20"]].concat();
    Service::start("sim", &args, ep, v)
}

/// A pose off the bus or out of a file, which the tests' own data makes
/// finite.
pub fn pose(p: &isfm_proto::Pose) -> nalgebra::Isometry3<f64> {
    p.to_nalgebra().expect("finite pose")
}

/// A dataset's ground-truth poses by stamp.
pub fn ground_truth_poses(
    ds: &isfm_dataset::Dataset,
) -> std::collections::HashMap<i64, nalgebra::Isometry3<f64>> {
    ds.read_groundtruth()
        .expect("its ground truth")
        .expect("ground truth")
        .rows
        .iter()
        .map(|g| (g.stamp_ns, pose(&g.world_from_body)))
        .collect()
}
