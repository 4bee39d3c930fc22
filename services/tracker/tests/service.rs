//! The tracker service in-process on real loopback sessions: from a
//! dataset folder with broken images, and from the image topic with bad
//! payloads. Bad input is counted by cause, never fatal.

mod common;

use isfm_bus::testing::free_endpoint;
use isfm_bus::{HealthCounters, Pacing, Shutdown, TypedPublisher, TypedSubscriber, ZenohArgs};
use isfm_proto::{topics, CameraImage, FeatureFrame, PixelFormat, VehicleId};
use isfm_tracker::offline::gray_view;
use isfm_tracker::service::{run, TrackerConfig, TrackerSetup};
use isfm_tracker::KltConfig;
use std::fmt::Write as _;
use std::time::Duration;

const T: Duration = Duration::from_secs(30);

async fn sessions() -> (isfm_bus::Session, isfm_bus::Session) {
    let ep = free_endpoint().unwrap();
    let open = |listen: Vec<String>, connect: Vec<String>| async move {
        tokio::time::timeout(
            T,
            isfm_bus::open(&ZenohArgs::loopback_peer(&listen, &connect)),
        )
        .await
        .expect("open in time")
        .expect("open")
    };
    let a = open(vec![ep.clone()], vec![]).await;
    let b = open(vec![], vec![ep]).await;
    (a, b)
}

async fn next_frame(sub: &mut TypedSubscriber<FeatureFrame>) -> FeatureFrame {
    tokio::time::timeout(T, sub.recv())
        .await
        .expect("a frame in time")
        .expect("session open")
        .payload
}

fn count(list: &[isfm_proto::CauseCount], cause: &str) -> u64 {
    list.iter()
        .find(|c| c.cause == cause)
        .map_or(0, |c| c.count)
}

fn klt(ds: &isfm_dataset::Dataset) -> TrackerSetup {
    TrackerSetup::Klt {
        intrinsics: ds.camera(0).expect("cam0 calibration").intrinsics,
        config: KltConfig::default(),
        mask: None,
    }
}

/// A dataset whose image list names 4 good images, a missing file, a file
/// that is no image and an image of the wrong size: 4 frames published,
/// the rest counted.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dataset_with_broken_images_is_tracked_and_the_breakage_counted() {
    let Some(micro) = common::micro_dataset("tracker service from a dataset") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let cam = dir.path().join("mav0/cam0");
    std::fs::create_dir_all(cam.join("data")).unwrap();
    std::fs::copy(
        micro.camera_dir(0).join("sensor.yaml"),
        cam.join("sensor.yaml"),
    )
    .unwrap();
    let listing = micro.read_images(0).unwrap().rows;
    let mut csv = String::from("#timestamp [ns],filename\n");
    for (i, e) in listing.iter().take(7).enumerate() {
        let name = format!("{}.png", e.stamp_ns);
        match i {
            2 => {} // listed, never written: missing
            4 => std::fs::write(cam.join("data").join(&name), b"not a png").unwrap(),
            5 => image::GrayImage::from_pixel(10, 10, image::Luma([128]))
                .save(cam.join("data").join(&name))
                .unwrap(),
            _ => {
                std::fs::copy(&e.path, cam.join("data").join(&name)).unwrap();
            }
        }
        writeln!(csv, "{},{name}", e.stamp_ns).unwrap();
    }
    std::fs::write(cam.join("data.csv"), csv).unwrap();

    let (service, test) = sessions().await;
    let v = VehicleId::new("tracker-dataset").unwrap();
    let counters = HealthCounters::new("test");
    let mut features =
        TypedSubscriber::<FeatureFrame>::new(&test, topics::features(&v, 0), &counters)
            .await
            .unwrap();
    let config = TrackerConfig {
        vehicle: v.clone(),
        camera: 0,
        dataset: Some(dir.path().to_owned()),
        from_bus: false,
        tracker: klt(&micro),
        pacing: Pacing::FlatOut,
        wait_for_subscriber: Some(T),
        // No service here publishes health to wait for.
        drain_timeout: None,
    };
    let report = tokio::time::timeout(T, run(&service, config, Shutdown::never()))
        .await
        .expect("tracker in time")
        .expect("tracker");
    assert!(!report.interrupted);
    assert_eq!(report.published, 4, "{report:?}");
    let h = &report.health;
    assert_eq!(count(&h.invalid, "unreadable"), 2, "{h:?}");
    assert_eq!(count(&h.invalid, "wrong_size"), 1, "{h:?}");
    assert_eq!(h.received, 7);
    assert_eq!(h.status, "finished");
    let mut stamps = Vec::new();
    for _ in 0..4 {
        let f = next_frame(&mut features).await;
        assert!(!f.features.is_empty());
        stamps.push(f.stamp_ns);
    }
    let want: Vec<i64> = [0, 1, 3, 6].iter().map(|&i| listing[i].stamp_ns).collect();
    assert_eq!(stamps, want);
}

/// Images from the bus: good ones are tracked; a garbage payload, a
/// wrong camera, a wrong layout, a wrong size and a repeated stamp are
/// counted, and the service goes on.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_bus_images_are_counted_by_cause() {
    let Some(micro) = common::micro_dataset("tracker service from the bus") else {
        return;
    };
    let images = common::load_images(&micro, 0);
    let image = |i: usize| {
        let (stamp_ns, mat) = &images[i];
        let g = gray_view(mat).unwrap();
        CameraImage {
            stamp_ns: *stamp_ns,
            camera: 0,
            width: g.width,
            height: g.height,
            format: PixelFormat::Mono8,
            data: g.data.to_vec(),
        }
    };

    let (service, test) = sessions().await;
    let v = VehicleId::new("tracker-bus").unwrap();
    let counters = HealthCounters::new("test");
    let mut features =
        TypedSubscriber::<FeatureFrame>::new(&test, topics::features(&v, 0), &counters)
            .await
            .unwrap();
    let mut publisher = TypedPublisher::<CameraImage>::new(&test, topics::image(&v, 0))
        .await
        .unwrap();
    let config = TrackerConfig {
        vehicle: v.clone(),
        camera: 0,
        dataset: None,
        from_bus: true,
        tracker: klt(&micro),
        pacing: Pacing::FlatOut,
        wait_for_subscriber: None,
        // No service here publishes health to wait for.
        drain_timeout: None,
    };
    let (trigger, shutdown) = Shutdown::new();
    let task = tokio::spawn(async move { run(&service, config, shutdown).await });
    assert!(publisher.wait_for_subscriber(T).await.unwrap());

    publisher.put(&image(0)).await.unwrap();
    assert_eq!(next_frame(&mut features).await.stamp_ns, images[0].0);
    // Bad ones; only the wrong size (found by the tracker itself) and the
    // last good image reach the tracker's queue, so none is dropped as
    // overload.
    publisher.put_encoded(vec![0xde, 0xad]).await.unwrap();
    let mut other = image(1);
    other.camera = 1;
    publisher.put(&other).await.unwrap();
    let mut short = image(1);
    short.data.truncate(100);
    publisher.put(&short).await.unwrap();
    // Between the two good images, so that it is in time order.
    let mut small = image(1);
    small.stamp_ns = images[0].0 + 10_000_000;
    small.width = 10;
    small.height = 10;
    small.data.truncate(100);
    publisher.put(&small).await.unwrap();
    publisher.put(&image(0)).await.unwrap(); // not after the last one
    publisher.put(&image(1)).await.unwrap();
    let f = next_frame(&mut features).await;
    assert_eq!(f.stamp_ns, images[1].0);
    assert!(!f.features.is_empty());

    trigger.trigger();
    let report = tokio::time::timeout(T, task)
        .await
        .expect("stops in time")
        .expect("no panic")
        .expect("tracker");
    assert!(report.interrupted);
    assert_eq!(report.published, 2);
    let h = &report.health;
    assert_eq!(h.invalid.iter().map(|c| c.count).sum::<u64>(), 4, "{h:?}");
    assert_eq!(count(&h.invalid, "wrong_camera"), 1, "{h:?}");
    assert_eq!(count(&h.invalid, "wrong_format"), 1, "{h:?}");
    assert_eq!(count(&h.invalid, "wrong_size"), 1, "{h:?}");
    assert_eq!(count(&h.dropped, "out_of_order"), 1, "{h:?}");
    assert_eq!(h.status, "stopped");
}
