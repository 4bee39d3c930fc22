//! Real Zenoh sessions on loopback: explicit `tcp/127.0.0.1:PORT`
//! endpoints, multicast scouting off, every await under a timeout, and no
//! sleep used to wait for anything (publishers wait for a matching
//! subscriber instead).

use isfm_bus::testing::free_endpoint;
use isfm_bus::{HealthCounters, Shutdown, TypedPublisher, TypedSubscriber, ZenohArgs};
use isfm_proto::{topics, Health, ImuSample, VehicleId};
use std::future::Future;
use std::path::{Path, PathBuf};
use std::time::Duration;

const T: Duration = Duration::from_secs(20);

/// Awaits `f` or fails the test after [`T`], naming what was awaited.
async fn within<F: Future>(what: &str, f: F) -> F::Output {
    match tokio::time::timeout(T, f).await {
        Ok(v) => v,
        Err(_) => panic!("timed out after {T:?} waiting for {what}"),
    }
}

/// Two peers linked directly: `a` listens, `b` dials it.
async fn pair() -> (zenoh::Session, zenoh::Session) {
    let ep = free_endpoint().unwrap();
    let a = within(
        "peer a",
        isfm_bus::open(&ZenohArgs::loopback_peer(std::slice::from_ref(&ep), &[])),
    )
    .await
    .unwrap();
    let b = within(
        "peer b",
        isfm_bus::open(&ZenohArgs::loopback_peer(&[], std::slice::from_ref(&ep))),
    )
    .await
    .unwrap();
    (a, b)
}

fn imu(stamp_ns: i64) -> ImuSample {
    ImuSample {
        stamp_ns,
        gyro_rad_s: [0.01, 0.0, 0.0],
        accel_m_s2: [0.0, 0.0, 9.81],
    }
}

/// A validated IMU subscriber on `to` and a publisher on `from` that it
/// matches.
async fn imu_link(
    from: &zenoh::Session,
    to: &zenoh::Session,
    counters: &HealthCounters,
) -> (TypedPublisher<ImuSample>, TypedSubscriber<ImuSample>) {
    let v = VehicleId::default();
    let sub = within(
        "subscriber",
        TypedSubscriber::<ImuSample>::new(to, topics::imu(&v), counters),
    )
    .await
    .unwrap()
    .validated();
    let publisher = within("publisher", TypedPublisher::new(from, topics::imu(&v)))
        .await
        .unwrap();
    assert!(
        within("match", publisher.wait_for_subscriber(T))
            .await
            .unwrap(),
        "no subscriber matched: the sessions are not linked"
    );
    (publisher, sub)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn typed_messages_cross_with_sequence_numbers() {
    let (a, b) = pair().await;
    let counters = HealthCounters::new("test");
    let (mut publisher, mut sub) = imu_link(&a, &b, &counters).await;
    for i in 0..10 {
        within("put", publisher.put(&imu(i * 5_000_000)))
            .await
            .unwrap();
    }
    for i in 0..10u64 {
        let msg = within("message", sub.recv()).await.expect("session open");
        assert_eq!(msg.header.seq, i);
        assert_eq!(msg.payload, imu(i as i64 * 5_000_000));
    }
    assert_eq!(counters.snapshot().received, 10);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_and_implausible_input_is_counted_not_delivered() {
    let (a, b) = pair().await;
    let counters = HealthCounters::new("test");
    let (mut publisher, mut sub) = imu_link(&a, &b, &counters).await;
    let mut trailing = isfm_proto::encode(0, &imu(1)).unwrap();
    trailing.push(0);
    let health = isfm_proto::encode(0, &HealthCounters::new("x").snapshot()).unwrap();
    for bad in [vec![], vec![0xff; 7], trailing, health] {
        within("put", publisher.put_encoded(bad)).await.unwrap();
    }
    let mut nan = imu(2);
    nan.accel_m_s2[1] = f64::NAN;
    within("put", publisher.put(&nan)).await.unwrap();
    // One good message last: messages from one publisher arrive in order,
    // so once it is out every bad one before it has been counted.
    within("put", publisher.put(&imu(3))).await.unwrap();
    let good = within("good message", sub.recv()).await.unwrap();
    assert_eq!(good.payload, imu(3));
    let h = counters.snapshot();
    assert_eq!(h.received, 6);
    let invalid: Vec<(&str, u64)> = h
        .invalid
        .iter()
        .map(|c| (c.cause.as_str(), c.count))
        .collect();
    assert_eq!(
        invalid,
        [
            ("malformed_header", 2),
            ("non_finite", 1),
            ("trailing_bytes", 1),
            ("wrong_kind", 1)
        ]
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn messages_lost_on_the_way_are_counted_as_a_gap() {
    let (a, b) = pair().await;
    let counters = HealthCounters::new("test");
    let (mut publisher, mut sub) = imu_link(&a, &b, &counters).await;
    for i in 0..3 {
        within("put", publisher.put(&imu(i))).await.unwrap();
    }
    // Numbers 3..=9 never sent: what a router outage leaves behind.
    let after_outage = isfm_proto::encode(10, &imu(10)).unwrap();
    within("put", publisher.put_encoded(after_outage))
        .await
        .unwrap();
    let mut seqs = Vec::new();
    for _ in 0..4 {
        seqs.push(within("message", sub.recv()).await.unwrap().header.seq);
    }
    assert_eq!(seqs, [0, 1, 2, 10]);
    assert_eq!(counters.dropped_count(isfm_bus::sequence::GAP), 7);
    let h = counters.snapshot();
    assert_eq!(
        (h.dropped[0].cause.as_str(), h.dropped[0].count),
        ("gap", 7)
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_is_published_periodically_and_on_shutdown() {
    let (a, b) = pair().await;
    let v = VehicleId::new("veh").unwrap();
    let watcher = HealthCounters::new("watcher");
    let mut sub = within(
        "subscriber",
        TypedSubscriber::<Health>::new(&b, topics::health(&v, "svc"), &watcher),
    )
    .await
    .unwrap();
    let counters = HealthCounters::new("svc");
    counters.invalid("non_finite");
    counters.set_status("running");
    let (trigger, shutdown) = Shutdown::new();
    let task = isfm_bus::spawn_health(&a, &v, &counters, &shutdown);
    let first = within("first health", sub.recv()).await.unwrap();
    assert_eq!(first.payload.service, "svc");
    assert_eq!(first.payload.status, "running");
    assert_eq!(first.payload.invalid[0].count, 1);
    counters.set_status("stopping");
    trigger.trigger();
    within("health task", task).await.unwrap();
    // The last message says "stopping" (a periodic one may come before it).
    loop {
        let h = within("last health", sub.recv()).await.unwrap();
        if h.payload.status == "stopping" {
            break;
        }
    }
}

fn deploy(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../deploy")
        .join(name)
}

/// Checks that the two sessions reach each other: a message crosses.
async fn assert_linked(from: &zenoh::Session, to: &zenoh::Session) {
    let counters = HealthCounters::new("t");
    let (mut publisher, mut sub) = imu_link(from, to, &counters).await;
    within("put", publisher.put(&imu(7))).await.unwrap();
    assert_eq!(within("message", sub.recv()).await.unwrap().payload, imu(7));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn deploy_configs_parse_and_open() {
    // The files' fixed ports are replaced by free ones; everything else in
    // them is used as written.
    let ep = free_endpoint().unwrap();
    let router = within(
        "router",
        isfm_bus::open(&ZenohArgs {
            zenoh_config: Some(deploy("router.json5")),
            listen: vec![ep.clone()],
            no_multicast_scouting: true,
            ..ZenohArgs::default()
        }),
    )
    .await
    .unwrap();
    let client = within(
        "client",
        isfm_bus::open(&ZenohArgs {
            zenoh_config: Some(deploy("client.json5")),
            connect: vec![ep.clone()],
            ..ZenohArgs::default()
        }),
    )
    .await
    .unwrap();
    let peer = within(
        "peer",
        isfm_bus::open(&ZenohArgs {
            zenoh_config: Some(deploy("peer.json5")),
            listen: vec![free_endpoint().unwrap()],
            connect: vec![ep],
            no_multicast_scouting: true,
            ..ZenohArgs::default()
        }),
    )
    .await
    .unwrap();
    assert_linked(&client, &router).await;
    assert_linked(&peer, &client).await;
}

#[test]
fn every_deploy_file_parses() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "json5") {
            zenoh::Config::from_file(&path)
                .unwrap_or_else(|e| panic!("{} does not parse: {e}", path.display()));
            n += 1;
        }
    }
    assert!(n >= 5, "only {n} configs in {}", dir.display());
}

/// Makes a CA and a `localhost` certificate signed by it with the openssl
/// command; `None` (and the test skips) where openssl is not installed.
fn make_certs(dir: &Path) -> Option<()> {
    let run = |args: &[&str]| -> Option<()> {
        let out = std::process::Command::new("openssl")
            .args(args)
            .current_dir(dir)
            .output()
            .ok()?;
        assert!(
            out.status.success(),
            "openssl {args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        Some(())
    };
    let ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1"];
    run(&[
        &["req", "-x509", "-nodes", "-days", "2"][..],
        &ec,
        &[
            "-keyout",
            "ca-key.pem",
            "-out",
            "ca.pem",
            "-subj",
            "/CN=isfm test CA",
            "-addext",
            "basicConstraints=critical,CA:TRUE",
            "-addext",
            "keyUsage=critical,keyCertSign,cRLSign",
        ],
    ]
    .concat())?;
    run(&[
        &["req", "-nodes"][..],
        &ec,
        &[
            "-keyout",
            "router-key.pem",
            "-out",
            "router.csr",
            "-subj",
            "/CN=localhost",
        ],
    ]
    .concat())?;
    std::fs::write(
        dir.join("ext.cnf"),
        "subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n",
    )
    .unwrap();
    run(&[
        &["req", "-x509", "-nodes", "-days", "2"][..],
        &ec,
        &[
            "-keyout",
            "other-ca-key.pem",
            "-out",
            "other-ca.pem",
            "-subj",
            "/CN=another CA",
            "-addext",
            "basicConstraints=critical,CA:TRUE",
        ],
    ]
    .concat())?;
    // Signed by the CA, with the extensions of `ext`.
    let sign = |csr: &str, pem: &str, ext: &str| {
        run(&[
            "x509",
            "-req",
            "-in",
            csr,
            "-CA",
            "ca.pem",
            "-CAkey",
            "ca-key.pem",
            "-CAcreateserial",
            "-out",
            pem,
            "-days",
            "2",
            "-extfile",
            ext,
        ])
    };
    sign("router.csr", "router.pem", "ext.cnf")?;
    // A certificate per client role, its common name the role the
    // router's access control knows.
    std::fs::write(
        dir.join("client.cnf"),
        "basicConstraints=CA:FALSE\nextendedKeyUsage=clientAuth\n",
    )
    .unwrap();
    for (name, cn) in [("vehicle", "isfm-vehicle"), ("base", "isfm-base")] {
        let key = format!("{name}-key.pem");
        let csr = format!("{name}.csr");
        let pem = format!("{name}.pem");
        let subj = format!("/CN={cn}");
        run(&[
            &["req", "-nodes"][..],
            &ec,
            &["-keyout", &key, "-out", &csr, "-subj", &subj],
        ]
        .concat())?;
        sign(&csr, &pem, "client.cnf")?;
    }
    Some(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mutual_tls_and_the_acl_let_only_the_vehicle_publish_its_sensors() {
    let dir = tempfile::tempdir().unwrap();
    if make_certs(dir.path()).is_none() {
        eprintln!("skipping: the openssl command is not installed");
        return;
    }
    let p = |f: &str| format!("{:?}", dir.path().join(f).display().to_string());
    let port = free_endpoint()
        .unwrap()
        .rsplit(':')
        .next()
        .unwrap()
        .to_owned();
    let router = within(
        "tls router",
        isfm_bus::open(&ZenohArgs {
            zenoh_config: Some(deploy("router-tls.json5")),
            listen: vec![format!("tls/127.0.0.1:{port}")],
            cfg: vec![
                format!("transport/link/tls/listen_certificate:{}", p("router.pem")),
                format!(
                    "transport/link/tls/listen_private_key:{}",
                    p("router-key.pem")
                ),
                format!("transport/link/tls/root_ca_certificate:{}", p("ca.pem")),
            ],
            ..ZenohArgs::default()
        }),
    )
    .await
    .unwrap();
    // A client of the shipped config, trusting `ca`, with the certificate
    // of `role` (none: mutual TLS off on its side).
    let client_args = |ca: &str, role: Option<&str>| {
        let mut cfg = vec![
            format!("transport/link/tls/root_ca_certificate:{}", p(ca)),
            "connect/timeout_ms:3000".to_owned(),
        ];
        match role {
            Some(r) => {
                cfg.push(format!(
                    "transport/link/tls/connect_certificate:{}",
                    p(&format!("{r}.pem"))
                ));
                cfg.push(format!(
                    "transport/link/tls/connect_private_key:{}",
                    p(&format!("{r}-key.pem"))
                ));
            }
            None => cfg.push("transport/link/tls/enable_mtls:false".to_owned()),
        }
        ZenohArgs {
            zenoh_config: Some(deploy("client-tls.json5")),
            connect: vec![format!("tls/localhost:{port}")],
            cfg,
            ..ZenohArgs::default()
        }
    };
    let open = |what: &'static str, args: ZenohArgs| async move {
        within(what, isfm_bus::open(&args)).await
    };
    let vehicle = open("vehicle", client_args("ca.pem", Some("vehicle")))
        .await
        .unwrap();
    let base = open("base station", client_args("ca.pem", Some("base")))
        .await
        .unwrap();
    let listener = open("listener", client_args("ca.pem", Some("base")))
        .await
        .unwrap();
    // The vehicle's IMU reaches a base station.
    assert_linked(&vehicle, &listener).await;

    // A base station's IMU on the vehicle's key does not: its health,
    // which it may publish and which it sends after, does, so by the time
    // it is there the forged sample would have been too.
    let v = VehicleId::default();
    let counters = HealthCounters::new("t");
    let mut imu_sub = TypedSubscriber::<ImuSample>::new(&listener, topics::imu(&v), &counters)
        .await
        .unwrap();
    let mut health_sub =
        TypedSubscriber::<Health>::new(&listener, topics::health(&v, "logger"), &counters)
            .await
            .unwrap();
    let mut forged = TypedPublisher::<ImuSample>::new(&base, topics::imu(&v))
        .await
        .unwrap();
    let mut own = TypedPublisher::<Health>::new(&base, topics::health(&v, "logger"))
        .await
        .unwrap();
    assert!(
        within("the base's health matched", own.wait_for_subscriber(T))
            .await
            .unwrap()
    );
    within("put", forged.put(&imu(666))).await.unwrap();
    within("put", own.put(&HealthCounters::new("logger").snapshot()))
        .await
        .unwrap();
    within("the base's own health", health_sub.recv())
        .await
        .unwrap();
    assert!(imu_sub.try_recv().is_none(), "a base station published IMU");

    // The vehicle's state cache answers a base station through the ACL,
    // and a base station cannot pose as a cache.
    let cache = isfm_bus::PublicationCache::new(10);
    for seq in 0..5u64 {
        cache.push(seq, &[seq as u8; 3]);
    }
    let _serving = cache.serve(&vehicle, &topics::state(&v)).await.unwrap();
    let fake = isfm_bus::PublicationCache::new(10);
    fake.push(2, b"forged");
    let _forging = fake.serve(&base, &topics::state(&v)).await.unwrap();
    let got = within("the cache's answer", async {
        // The queryable's declaration travels as the subscriber's does:
        // ask until it is there.
        loop {
            let got = isfm_bus::cache::recover(&listener, &topics::state(&v), 1, 3, T)
                .await
                .unwrap();
            if !got.is_empty() {
                break got;
            }
        }
    })
    .await;
    assert_eq!(got, vec![vec![1u8; 3], vec![2u8; 3], vec![3u8; 3]]);

    // Without a certificate, or trusting another CA: refused at the
    // handshake, so a client cannot open.
    let unauthenticated = open("client without a certificate", client_args("ca.pem", None)).await;
    assert!(
        unauthenticated.is_err(),
        "a client without a certificate opened"
    );
    let wrong = open(
        "untrusting client",
        client_args("other-ca.pem", Some("vehicle")),
    )
    .await;
    assert!(wrong.is_err(), "a client without the CA opened a session");
    drop(router);
}
