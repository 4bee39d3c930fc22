//! A partition between the vehicle and its base station, across a real
//! network boundary: the base (a logger) runs in a network namespace of its
//! own, joined to the vehicle's by a veth pair, and the link is cut for
//! 10 s of sensor time by dropping every packet in the base's namespace (a
//! radio outage: nothing is refused, everything vanishes).
//!
//! The vehicle has everything it needs on board, so its estimate must not
//! notice; the base must record again after the heal, get back every
//! state it missed from the estimator's publication cache, and count the
//! loss of the streams that have none. Needs root (namespaces, veth,
//! iptables): skipped otherwise.

use crate::util::{health_of, health_until, vehicle, within, Service};
use isfm_bus::testing::free_endpoint;
use isfm_bus::{HealthCounters, Mode, TypedSubscriber, ZenohArgs};
use isfm_proto::{topics, MessageKind, StateEstimate};
use std::process::Command;

/// The cut starts at this sensor time and lasts [`CUT_NS`].
const CUT_AT_NS: i64 = 6_000_000_000;
const CUT_NS: i64 = 10_000_000_000;
const DURATION: &str = "24";

/// Runs a command that must succeed (test set-up, not the system under
/// test).
fn sh(args: &[&str]) -> Result<(), String> {
    let out = Command::new(args[0])
        .args(&args[1..])
        .output()
        .map_err(|e| format!("{}: {e}", args.join(" ")))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "{}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// The base station's namespace and the veth pair to it; removed when
/// dropped, whatever the test did.
struct BaseNetns {
    name: String,
    host_if: String,
    vehicle_ip: String,
}

impl BaseNetns {
    fn create() -> Result<Self, String> {
        let id = std::process::id() % 10_000;
        let subnet = id % 250;
        let n = BaseNetns {
            name: format!("isfm-base-{id}"),
            host_if: format!("isfmv{id}"),
            vehicle_ip: format!("10.231.{subnet}.1"),
        };
        // A namespace of an earlier, killed run of the same pid.
        n.remove();
        let base_if = format!("isfmb{id}");
        let base_ip = format!("10.231.{subnet}.2/24");
        sh(&["ip", "netns", "add", &n.name])?;
        sh(&[
            "ip", "link", "add", &n.host_if, "type", "veth", "peer", "name", &base_if,
        ])?;
        sh(&["ip", "link", "set", &base_if, "netns", &n.name])?;
        sh(&[
            "ip",
            "addr",
            "add",
            &format!("{}/24", n.vehicle_ip),
            "dev",
            &n.host_if,
        ])?;
        sh(&["ip", "link", "set", &n.host_if, "up"])?;
        n.exec(&["ip", "addr", "add", &base_ip, "dev", &base_if])?;
        n.exec(&["ip", "link", "set", &base_if, "up"])?;
        n.exec(&["ip", "link", "set", "lo", "up"])?;
        // Rules can be set here, or the cut cannot be made.
        n.exec(&["iptables", "-L", "INPUT"])?;
        Ok(n)
    }

    fn exec(&self, args: &[&str]) -> Result<(), String> {
        sh(&[&["ip", "netns", "exec", &self.name][..], args].concat())
    }

    /// Every packet in or out of the base is dropped from now on.
    fn cut(&self) {
        for chain in ["INPUT", "OUTPUT"] {
            self.exec(&["iptables", "-A", chain, "-j", "DROP"])
                .expect("cut the link");
        }
    }

    fn heal(&self) {
        self.exec(&["iptables", "-F"]).expect("heal the link");
    }

    fn remove(&self) {
        let _ = sh(&["ip", "link", "del", &self.host_if]);
        let _ = sh(&["ip", "netns", "del", &self.name]);
    }
}

impl Drop for BaseNetns {
    fn drop(&mut self) {
        self.remove();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_partition_leaves_the_vehicle_estimating_and_the_base_loses_no_state() {
    // Real time: alone, so that the pace is the pace.
    let _machine = crate::util::alone_on_the_machine().await;
    let base = match BaseNetns::create() {
        Ok(n) => n,
        Err(e) => {
            eprintln!("SKIPPED: a network namespace for the base station cannot be made here ({e}); run as root with iproute2 and iptables");
            return;
        }
    };
    // The router is the vehicle's: its services reach it on loopback, the
    // base over the veth.
    let local = free_endpoint().unwrap();
    let port = local.rsplit(':').next().expect("endpoint port");
    let radio = format!("tcp/{}:{port}", base.vehicle_ip);
    let mut router = Service::spawn(
        "router",
        &[
            "router",
            "--listen",
            &local,
            "--listen",
            &radio,
            "--no-multicast-scouting",
        ],
    );
    let client = ZenohArgs {
        mode: Some(Mode::Client),
        connect: vec![local.clone()],
        no_multicast_scouting: true,
        cfg: vec!["connect/timeout_ms:20000".to_owned()],
        ..ZenohArgs::default()
    };
    let session = within("a vehicle-side session", isfm_bus::open(&client))
        .await
        .expect("client session");

    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("sim");
    crate::util::write_dataset(&data, DURATION, "5").await;
    let v = vehicle("partition");
    let counters = HealthCounters::new("test");
    let mut states = TypedSubscriber::<StateEstimate>::new(&session, topics::state(&v), &counters)
        .await
        .unwrap();
    let mut est_health = health_of(&session, &v, "estimator").await;
    let mut logger_health = health_of(&session, &v, "logger").await;

    // The base station: a logger in its namespace, a client of the
    // vehicle's router over the veth.
    let rec = dir.path().join("base.mcap");
    let mut logger = Service::spawn_in_netns(
        &base.name,
        "logger",
        &[
            "logger",
            "--mode",
            "client",
            "--connect",
            &radio,
            "--no-multicast-scouting",
            "--vehicle",
            v.as_str(),
            "--output",
            rec.to_str().expect("utf-8 path"),
        ],
    );
    health_until(&mut logger_health, "the base's logger", |_| true).await;

    let est = crate::util::start_estimator_with(
        &session,
        &local,
        &v,
        &data,
        &["--mode", "client", "--no-fast-state"],
    )
    .await;
    // The base is unreachable for part of the run: the sim's end waits
    // for the estimator only as long as it takes.
    let mut sim = crate::util::publish_sim(
        &local,
        &v,
        DURATION,
        "5",
        &[
            "--mode",
            "client",
            "--only",
            "imu",
            "--only",
            "features",
            "--drain-timeout",
            "5",
        ],
    );

    // Every state the vehicle publishes, as the vehicle sees them; the
    // link is cut at CUT_AT_NS and healed CUT_NS later, in sensor time.
    let end_ns = DURATION.parse::<i64>().unwrap() * 1_000_000_000;
    let mut seen: Vec<(u64, StateEstimate)> = Vec::new();
    let mut cut = false;
    let mut healed = false;
    within("the vehicle's states to the end", async {
        loop {
            let s = states.recv().await.expect("session open");
            let t = s.payload.stamp_ns;
            if !cut && t >= CUT_AT_NS {
                base.cut();
                cut = true;
            }
            if cut && !healed && t >= CUT_AT_NS + CUT_NS {
                base.heal();
                healed = true;
            }
            seen.push((s.header.seq, s.payload));
            if t >= end_ns {
                break;
            }
        }
    })
    .await;
    assert!(sim.wait().await.success(), "the sim did not finish");
    assert!(healed, "the run ended before the heal");

    // The vehicle did not notice: the estimator lost no input, and its
    // states reached a reader on the vehicle. That reader is a reader like
    // the base: at a clock's pace the estimator drops a state for a full
    // link rather than stall, so a rare single drop is by design (seen once
    // in a CI run: one state missing here during the cut, the estimator's
    // inputs whole). The bound catches a stall, or the cut spilling over
    // onto the vehicle's own links, not that.
    let holes: Vec<(String, i64, u64)> = seen
        .windows(2)
        .filter(|w| w[1].0 != w[0].0 + 1 || w[1].1.stamp_ns - w[0].1.stamp_ns > 5_500_000)
        .map(|w| {
            let text = format!(
                "seq {}→{} at {:.3}→{:.3} s",
                w[0].0,
                w[1].0,
                w[0].1.stamp_ns as f64 * 1e-9,
                w[1].1.stamp_ns as f64 * 1e-9
            );
            (text, w[1].1.stamp_ns - w[0].1.stamp_ns, w[1].0 - w[0].0 - 1)
        })
        .collect();
    est.signal("-INT");
    let h = health_until(&mut est_health, "the estimator's last health", |h| {
        h.status.starts_with("stopped")
    })
    .await;
    eprintln!(
        "partition: holes at the vehicle: {:?}; estimator {}",
        holes.iter().map(|x| &x.0).collect::<Vec<_>>(),
        h.summary()
    );
    assert!(h.dropped.is_empty(), "the estimator lost inputs: {h:?}");
    let missing: u64 = holes.iter().map(|x| x.2).sum();
    let longest_ns = holes.iter().map(|x| x.1).max().unwrap_or(0);
    assert!(
        missing * 200 <= seen.len() as u64 && longest_ns <= 100_000_000,
        "the vehicle's own state stream stalled or lost more than 0.5 %: {holes:?}"
    );

    // The base recorded again after the heal and counted what it missed.
    logger.signal("-TERM");
    let lh = health_until(&mut logger_health, "the logger's last health", |h| {
        h.status.starts_with("stopped")
    })
    .await;
    assert!(logger.wait().await.success());
    let recording = isfm_logger::read(&rec).expect("the base's recording");
    assert!(recording.damage.is_none(), "{:?}", recording.damage);
    let schema = MessageKind::State.schema_name();
    let key = topics::state(&v);
    let recorded: Vec<_> = recording
        .messages
        .iter()
        .filter(|m| m.schema == schema && m.key == key)
        .map(|m| isfm_proto::decode::<StateEstimate>(&m.data).expect("recorded state"))
        .collect();
    let last = recorded.last().expect("recorded states").payload.stamp_ns;
    let before = recorded
        .iter()
        .filter(|s| s.payload.stamp_ns < CUT_AT_NS)
        .count();
    let after = recorded
        .iter()
        .filter(|s| s.payload.stamp_ns > CUT_AT_NS + CUT_NS)
        .count();
    // The estimator numbers its states from 0: it published up to the last
    // the vehicle's reader saw.
    let published = seen.last().map_or(0, |(seq, _)| seq + 1);
    let lost = published as i64 - recorded.len() as i64;
    let gap = lh
        .dropped
        .iter()
        .find(|c| c.cause == "gap")
        .map_or(0, |c| c.count);
    eprintln!(
        "partition: vehicle published {published} states ({} seen on the vehicle), base {} \
         ({before} before the cut, {after} after the heal, {lost} lost), logger counted gap={gap}",
        seen.len(),
        recorded.len()
    );
    assert!(
        before > 0 && after > 0,
        "the base recorded nothing on one side of the cut"
    );
    assert!(
        last >= end_ns,
        "the base's recording stops at {last} ns, not at the end"
    );
    // What reached the base is what the vehicle published (where the
    // vehicle's reader has it too).
    for r in &recorded {
        assert!(
            r.header.seq < published,
            "a state the vehicle never published"
        );
        if let Ok(i) = seen.binary_search_by_key(&r.header.seq, |(seq, _)| *seq) {
            assert_eq!(
                seen[i].1, r.payload,
                "a state changed on its way to the base"
            );
        }
    }
    // None is missing (but what the vehicle's own reader missed, see
    // above): what the cut kept from the base, the logger asked
    // back from the estimator's publication cache after the heal, and
    // wrote in sequence order. The other streams (IMU, features, health)
    // have no cache: their loss is counted.
    assert_eq!(lost, 0, "the base lost states across the cut");
    assert!(
        recorded
            .windows(2)
            .all(|w| w[1].header.seq == w[0].header.seq + 1),
        "the base's states are not in sequence order"
    );
    assert!(gap > 0, "the uncached streams' loss is not counted");
    router.signal("-TERM");
    let _ = router.wait().await;
}
