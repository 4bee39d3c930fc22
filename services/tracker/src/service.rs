//! The tracker on the bus: `isfm tracker`.
//!
//! Takes the images of one camera — from an EuRoC dataset folder (paced at
//! dataset time × `--rate`, or flat out) or from
//! `isfm/{vehicle}/cam/{n}/image` ([`CameraImage`]) — runs them through any
//! [`Tracker`] ([`KltTracker`] on the pixels, or [`CsvReplay`] of the
//! dataset's `features.csv`) and publishes a [`FeatureFrame`] per image on
//! `isfm/{vehicle}/cam/{n}/features`, plus [`isfm_proto::Health`] on
//! `isfm/{vehicle}/health/tracker` about once a second.
//!
//! OpenCV calls block for milliseconds, so the tracker runs on a blocking
//! thread of its own (`spawn_blocking`) fed through a short queue; the
//! async side only reads the source, paces it and publishes. A slow
//! tracker then holds a dataset source back (the queue is bounded) and
//! makes a live bus source drop images (`overload`) instead of falling
//! ever further behind.
//!
//! No bad image is fatal. Health causes:
//!
//! | cause | counted as | what |
//! | --- | --- | --- |
//! | decoder causes (`truncated`, …) | invalid | a bus payload that does not decode |
//! | `unreadable` | invalid | an image file missing or not decodable |
//! | `wrong_size` | invalid | an image whose size differs from the calibration |
//! | `wrong_format` | invalid | a bus image that is not `Mono8` with `width × height` bytes |
//! | `wrong_camera` | invalid | a bus image of another camera than this tracker's |
//! | `negative_stamp` | invalid | a bus image stamped before the epoch |
//! | `bad_listing_row` | invalid | a row of `cam{n}/data.csv` or `features.csv` the reader skipped |
//! | `out_of_order` | dropped | a bus image not after the previous one (the tracker needs time order) |
//! | `overload` | dropped | a bus image that came while the tracker's queue was full |
//! | `track_failed` | dropped | any other tracker error (the next image is tracked against the last good one) |

use crate::cli::{camera_intrinsics, KltArgs};
use crate::offline::{gray_view, make_tracker, read_gray};
use crate::{CsvReplay, GrayImage, ImageInput, KltConfig, TrackError, Tracker};
use anyhow::Context as _;
use isfm_bus::{
    Event, Events, HealthCounters, Pacer, Pacing, PacingArgs, Shutdown, TypedPublisher,
    TypedSubscriber, ZenohArgs,
};
use isfm_dataset::Dataset;
use isfm_proto::{topics, CameraImage, CameraIntrinsics, FeatureFrame, VehicleId};
use std::path::PathBuf;
use std::time::Duration;
use tokio::sync::mpsc;

#[cfg(doc)]
use crate::KltTracker;

/// The service's name on its health topic.
pub const SERVICE: &str = "tracker";

/// Images waiting for the tracker thread. Short, so that a live source
/// sees overload within a few frames (150 ms at 20 Hz) instead of queueing
/// seconds of latency.
pub const QUEUE_LEN: usize = 3;

/// Which [`Tracker`] implementation runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum TrackerKind {
    /// OpenCV pyramidal KLT on the images.
    Klt,
    /// Replay of the dataset's `mav0/cam<N>/features.csv`, matched by time
    /// stamp; no pixels needed.
    Replay,
}

/// How the chosen tracker is set up.
// Made once per run: boxing the large variant would buy nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
pub enum TrackerSetup {
    /// [`crate::KltTracker`] with this lens model, tuning and optional
    /// mask image.
    Klt {
        /// The camera model (from `sensor.yaml` or a Kalibr camchain).
        intrinsics: CameraIntrinsics,
        /// Tuning.
        config: KltConfig,
        /// A mask image of the camera's size (black: never track there).
        mask: Option<PathBuf>,
    },
    /// [`CsvReplay`] of [`TrackerConfig::dataset`]'s `features.csv`.
    Replay,
}

/// What [`run`] does.
#[derive(Clone, Debug)]
pub struct TrackerConfig {
    /// The vehicle whose topics are read and written.
    pub vehicle: VehicleId,
    /// The camera index `n`.
    pub camera: u8,
    /// An EuRoC dataset folder: the images' source unless `from_bus`, and
    /// the feature file of a replay.
    pub dataset: Option<PathBuf>,
    /// Take the images from `isfm/{vehicle}/cam/{n}/image` instead of the
    /// dataset; the run then lasts until shutdown.
    pub from_bus: bool,
    /// The tracker.
    pub tracker: TrackerSetup,
    /// How fast a dataset is played (ignored for the bus: it comes as it
    /// comes).
    pub pacing: Pacing,
    /// Before the first frame, wait this long at most for a subscriber to
    /// the features topic (so a flat-out run is not lost to nobody).
    pub wait_for_subscriber: Option<Duration>,
    /// At the end of a dataset, wait for every service that takes input
    /// to have handled the last frame, giving up on one that has not moved
    /// for this long ([`isfm_bus::Drain`]); `None` closes at once.
    pub drain_timeout: Option<Duration>,
}

/// What a run did.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackerReport {
    /// Feature frames published.
    pub published: u64,
    /// The final health counters.
    pub health: isfm_proto::Health,
    /// Whether the run stopped on shutdown before the source's end.
    pub interrupted: bool,
}

impl std::fmt::Display for TrackerReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} frames published{}; {}",
            self.published,
            if self.interrupted {
                " (interrupted)"
            } else {
                ""
            },
            self.health.summary()
        )
    }
}

/// Why the tracker service failed (bad images are not failures: they are
/// counted).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ServiceError {
    /// The bus failed.
    #[error(transparent)]
    Bus(#[from] isfm_bus::BusError),
    /// The tracker could not be set up.
    #[error(transparent)]
    Tracker(#[from] TrackError),
    /// The dataset could not be used.
    #[error(transparent)]
    Dataset(#[from] isfm_dataset::Error),
    /// The configuration is unusable.
    #[error("{0}")]
    Config(String),
    /// The tracker thread panicked.
    #[error("the tracker thread panicked")]
    Panicked,
}

/// One image for the tracker thread.
enum Job {
    /// A dataset image (`None`: a replay that needs only the stamp).
    File {
        stamp_ns: i64,
        path: Option<PathBuf>,
    },
    /// An image from the bus.
    Bus(CameraImage),
}

/// Where the images come from.
enum Source {
    /// A dataset's images (or a replay's stamps), in time order.
    Dataset(Vec<Job>),
    /// The camera's image topic.
    Bus(TypedSubscriber<CameraImage>),
}

/// An image that gave no frame, and why.
struct Skip {
    stamp_ns: i64,
    cause: &'static str,
    invalid: bool,
    detail: String,
}

/// Publishes feature frames from the configured source until its end (a
/// dataset) or `shutdown`; publishes health about once a second and a last
/// time before returning.
pub async fn run(
    session: &isfm_bus::Session,
    config: TrackerConfig,
    shutdown: Shutdown,
) -> Result<TrackerReport, ServiceError> {
    let counters = HealthCounters::new(SERVICE);
    let dataset = match &config.dataset {
        Some(dir) => Some(Dataset::open(dir)?),
        None => None,
    };
    let (tracker, needs_images, replay_stamps) =
        build_tracker(&config, dataset.as_ref(), &counters)?;
    let jobs = match (&dataset, config.from_bus) {
        (_, true) => None,
        (Some(d), false) => Some(dataset_jobs(d, config.camera, replay_stamps, &counters)?),
        (None, false) => {
            return Err(ServiceError::Config(
                "no image source: give a dataset or take images from the bus".into(),
            ))
        }
    };

    // The health task stops when the run does or on shutdown, whichever
    // comes first, and sends the final counts before it ends.
    let interrupted = isfm_bus::with_health(
        session,
        &config.vehicle,
        &counters,
        pipeline(
            session,
            &config,
            tracker,
            needs_images,
            jobs,
            &counters,
            shutdown,
        ),
        isfm_bus::finished_or_stopped,
    )
    .await?;
    let health = counters.snapshot();
    Ok(TrackerReport {
        published: health.published,
        health,
        interrupted,
    })
}

/// The tracker, whether it reads pixels, and (for a replay) the stamps of
/// its recorded frames.
type Built = (Box<dyn Tracker + Send>, bool, Option<Vec<i64>>);

fn build_tracker(
    config: &TrackerConfig,
    dataset: Option<&Dataset>,
    counters: &HealthCounters,
) -> Result<Built, ServiceError> {
    match &config.tracker {
        TrackerSetup::Klt {
            intrinsics,
            config: klt,
            mask,
        } => {
            let t = make_tracker(config.camera, *intrinsics, klt, mask.as_deref())?;
            Ok((Box::new(t), true, None))
        }
        TrackerSetup::Replay => {
            let d = dataset.ok_or_else(|| {
                ServiceError::Config("a replay needs the dataset holding features.csv".into())
            })?;
            let (replay, rejected) = CsvReplay::open(d, config.camera)?;
            for _ in 0..rejected {
                counters.invalid("bad_listing_row");
            }
            if rejected > 0 {
                tracing::warn!(rejected, "rows of features.csv skipped");
            }
            let stamps = replay.stamps();
            Ok((Box::new(replay), false, Some(stamps)))
        }
    }
}

/// The dataset's images of `camera` (or, for a replay, its recorded
/// stamps) as jobs in time order.
fn dataset_jobs(
    dataset: &Dataset,
    camera: u8,
    replay_stamps: Option<Vec<i64>>,
    counters: &HealthCounters,
) -> Result<Vec<Job>, ServiceError> {
    if let Some(stamps) = replay_stamps {
        let jobs = stamps
            .into_iter()
            .map(|stamp_ns| Job::File {
                stamp_ns,
                path: None,
            })
            .collect();
        return Ok(jobs);
    }
    let listing = dataset.read_images(camera)?;
    for r in &listing.rejected {
        if counters.invalid("bad_listing_row") {
            tracing::warn!(line = r.line, cause = r.cause, detail = %r.detail,
                "skipping a row of the image list (logged once)");
        }
    }
    Ok(listing
        .rows
        .into_iter()
        .map(|e| Job::File {
            stamp_ns: e.stamp_ns,
            path: Some(e.path),
        })
        .collect())
}

/// Source → tracker thread → publisher; `Ok(true)` when shutdown cut a
/// dataset short (a bus source always ends that way).
async fn pipeline(
    session: &isfm_bus::Session,
    config: &TrackerConfig,
    tracker: Box<dyn Tracker + Send>,
    needs_images: bool,
    jobs: Option<Vec<Job>>,
    counters: &HealthCounters,
    shutdown: Shutdown,
) -> Result<bool, ServiceError> {
    let camera = config.camera;
    // Live images come at the camera's pace: a stalled reader of the
    // features must not hold the tracker back.
    let congestion = match jobs {
        Some(_) => config.pacing.congestion(),
        None => isfm_bus::Congestion::Drop,
    };
    let mut publisher = TypedPublisher::<FeatureFrame>::with_congestion(
        session,
        topics::features(&config.vehicle, camera),
        congestion,
    )
    .await?
    .with_counters(counters);
    // Declared before waiting for subscribers, so that no image published
    // meanwhile is missed.
    let source = match jobs {
        Some(jobs) => Source::Dataset(jobs),
        None => Source::Bus(
            TypedSubscriber::<CameraImage>::new(
                session,
                topics::image(&config.vehicle, camera),
                counters,
            )
            .await?,
        ),
    };
    let stall = config.drain_timeout.filter(|_| jobs_are_dataset(&source));
    let mut drain = isfm_bus::Drain::start(session, &config.vehicle, SERVICE, stall).await?;
    publisher
        .wait_for_subscriber_or_warn(config.wait_for_subscriber)
        .await?;
    counters.set_status("tracking");

    let (job_tx, job_rx) = mpsc::channel::<Job>(QUEUE_LEN);
    let (out_tx, mut out_rx) = mpsc::unbounded_channel::<Result<FeatureFrame, Skip>>();
    let worker =
        tokio::task::spawn_blocking(move || work(tracker, camera, needs_images, job_rx, out_tx));

    let feed = async {
        match source {
            Source::Dataset(jobs) => {
                feed_dataset(jobs, job_tx, config.pacing, counters, shutdown).await
            }
            Source::Bus(images) => {
                feed_bus(images, job_tx, camera, needs_images, counters, shutdown).await
            }
        }
    };
    let publish = async {
        let mut last_stamp = i64::MIN;
        // Ends when the tracker thread does (its sender dropped), which it
        // does once the feed has ended and the queue is empty.
        while let Some(outcome) = out_rx.recv().await {
            match outcome {
                Ok(frame) => {
                    publisher.put(&frame).await?;
                    counters.stamp(frame.stamp_ns);
                    last_stamp = last_stamp.max(frame.stamp_ns);
                }
                Err(skip) => {
                    let first = if skip.invalid {
                        counters.invalid(skip.cause)
                    } else {
                        counters.dropped(skip.cause)
                    };
                    if first {
                        tracing::warn!(stamp_ns = skip.stamp_ns, cause = skip.cause,
                            detail = %skip.detail, "image not tracked (logged once per cause)");
                    }
                }
            }
        }
        Ok::<i64, ServiceError>(last_stamp)
    };
    // A publish error drops the receiver, which stops the tracker thread,
    // which closes the queue, which stops the feed: both futures end.
    let (interrupted, published) = tokio::join!(feed, publish);
    worker.await.map_err(|_| ServiceError::Panicked)?;
    let last_stamp = published?;
    if !interrupted {
        counters.set_status("waiting for the consumers to drain");
        drain.finish(last_stamp).await;
    }
    Ok(interrupted)
}

/// Whether the frames come from a dataset (which ends, and is drained at
/// its end) rather than the bus.
fn jobs_are_dataset(source: &Source) -> bool {
    matches!(source, Source::Dataset(_))
}

/// Plays the dataset's jobs into the queue; `true` if shutdown cut it short.
async fn feed_dataset(
    jobs: Vec<Job>,
    queue: mpsc::Sender<Job>,
    pacing: Pacing,
    counters: &HealthCounters,
    mut shutdown: Shutdown,
) -> bool {
    let mut pacer = Pacer::new(pacing);
    for job in jobs {
        let stamp_ns = match &job {
            Job::File { stamp_ns, .. } => *stamp_ns,
            Job::Bus(image) => image.stamp_ns,
        };
        if !pacer.wait(stamp_ns, &mut shutdown).await {
            return true;
        }
        counters.received();
        // A full queue holds the dataset back: every image gets tracked.
        tokio::select! {
            sent = queue.send(job) => if sent.is_err() { return false },
            _ = shutdown.wait() => return true,
        }
    }
    false
}

/// Forwards bus images into the queue until shutdown or the session
/// closes; always `true` (a live source has no end of its own).
async fn feed_bus(
    images: TypedSubscriber<CameraImage>,
    queue: mpsc::Sender<Job>,
    camera: u8,
    needs_images: bool,
    counters: &HealthCounters,
    shutdown: Shutdown,
) -> bool {
    let mut last_ns: Option<i64> = None;
    let mut events = Events::new(shutdown).input(images, |e| e.payload);
    loop {
        let image = match events.next().await {
            Some(Event::Input(image)) => image,
            Some(Event::Tick) => continue,
            Some(Event::Stop) | None => return true,
        };
        let count = |invalid: bool, cause: &'static str| {
            let first = if invalid {
                counters.invalid(cause)
            } else {
                counters.dropped(cause)
            };
            if first {
                tracing::warn!(
                    stamp_ns = image.stamp_ns,
                    cause,
                    "dropping an image (logged once per cause)"
                );
            }
        };
        if image.camera != camera {
            count(true, "wrong_camera");
            continue;
        }
        if image.stamp_ns < 0 {
            count(true, "negative_stamp");
            continue;
        }
        // Checked here, not on the tracker thread, so that a bad image
        // takes no place in the queue and no place in the time order.
        if needs_images && GrayImage::from_camera_image(&image).is_none() {
            count(true, "wrong_format");
            continue;
        }
        if last_ns.is_some_and(|t| image.stamp_ns <= t) {
            count(false, "out_of_order");
            continue;
        }
        let stamp_ns = image.stamp_ns;
        match queue.try_send(Job::Bus(image)) {
            Ok(()) => last_ns = Some(stamp_ns),
            Err(mpsc::error::TrySendError::Full(Job::Bus(image))) => {
                if counters.dropped("overload") {
                    tracing::warn!(
                        stamp_ns = image.stamp_ns,
                        "the tracker is behind: dropping images (logged once)"
                    );
                }
            }
            Err(_) => return true,
        }
    }
}

/// The tracker thread: tracks each job and sends the outcome back, until
/// the queue closes or nobody listens.
fn work(
    mut tracker: Box<dyn Tracker + Send>,
    camera: u8,
    needs_images: bool,
    mut jobs: mpsc::Receiver<Job>,
    out: mpsc::UnboundedSender<Result<FeatureFrame, Skip>>,
) {
    while let Some(job) = jobs.blocking_recv() {
        let outcome = track_job(tracker.as_mut(), camera, needs_images, job);
        if out.send(outcome).is_err() {
            return;
        }
    }
}

fn track_job(
    tracker: &mut dyn Tracker,
    camera: u8,
    needs_images: bool,
    job: Job,
) -> Result<FeatureFrame, Skip> {
    let skip = |stamp_ns, cause, detail: String| Skip {
        stamp_ns,
        cause,
        invalid: true,
        detail,
    };
    let track = |tracker: &mut dyn Tracker, stamp_ns, image: Option<GrayImage<'_>>| {
        let input = ImageInput {
            stamp_ns,
            camera,
            image,
        };
        tracker.track(&input).map_err(|e| {
            let (cause, invalid) = match e {
                TrackError::ImageSize { .. } | TrackError::ImageData { .. } => ("wrong_size", true),
                TrackError::WrongCamera { .. } => ("wrong_camera", true),
                _ => ("track_failed", false),
            };
            Skip {
                stamp_ns,
                cause,
                invalid,
                detail: e.to_string(),
            }
        })
    };
    match job {
        Job::File { stamp_ns, path } => match path.filter(|_| needs_images) {
            None => track(tracker, stamp_ns, None),
            Some(path) => {
                let mat = read_gray(&path).map_err(|e| {
                    skip(stamp_ns, "unreadable", format!("{}: {e}", path.display()))
                })?;
                let image = gray_view(&mat).ok_or_else(|| {
                    skip(
                        stamp_ns,
                        "unreadable",
                        format!("{}: unexpected layout", path.display()),
                    )
                })?;
                track(tracker, stamp_ns, Some(image))
            }
        },
        Job::Bus(image) => {
            // The layout was checked before the image was queued.
            let gray = GrayImage::from_camera_image(&image).filter(|_| needs_images);
            track(tracker, image.stamp_ns, gray)
        }
    }
}

/// Arguments of `isfm tracker`.
#[derive(Clone, Debug, clap::Args)]
pub struct TrackerServiceArgs {
    /// EuRoC dataset folder (the one holding `mav0`, or `mav0` itself):
    /// the images of `mav0/cam<N>` unless --from-bus, the calibration
    /// unless --camchain, and the features.csv of --tracker replay.
    #[arg(long, value_name = "DIR", required_unless_present = "from_bus")]
    pub dataset: Option<PathBuf>,
    /// Camera index N.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub cam: u8,
    /// Take the images from isfm/{vehicle}/cam/N/image instead of the
    /// dataset (Mono8 only); runs until ctrl-c.
    #[arg(long)]
    pub from_bus: bool,
    /// Which tracker: klt (OpenCV KLT on the images) or replay (the
    /// dataset's features.csv, matched by stamp).
    #[arg(long, value_enum, default_value_t = TrackerKind::Klt)]
    pub tracker: TrackerKind,
    /// The KLT tracker's options (a replay ignores them).
    #[command(flatten)]
    pub klt: KltArgs,
    /// How fast to play a dataset.
    #[command(flatten)]
    pub pacing: PacingArgs,
    /// How to reach the bus.
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

impl TrackerServiceArgs {
    /// The service configuration these arguments describe.
    pub fn config(&self) -> anyhow::Result<TrackerConfig> {
        let tracker = match self.tracker {
            TrackerKind::Klt => {
                let dataset = match &self.dataset {
                    Some(dir) => Some(
                        Dataset::open(dir)
                            .with_context(|| format!("opening dataset {}", dir.display()))?,
                    ),
                    None => None,
                };
                TrackerSetup::Klt {
                    intrinsics: camera_intrinsics(
                        dataset.as_ref(),
                        self.klt.camchain.as_deref(),
                        self.cam,
                    )?,
                    config: self.klt.config()?,
                    mask: self.klt.mask.clone(),
                }
            }
            TrackerKind::Replay => {
                anyhow::ensure!(
                    self.dataset.is_some(),
                    "--tracker replay needs --dataset (its features.csv)"
                );
                TrackerSetup::Replay
            }
        };
        Ok(TrackerConfig {
            vehicle: self.zenoh.vehicle.clone(),
            camera: self.cam,
            dataset: self.dataset.clone(),
            from_bus: self.from_bus,
            tracker,
            pacing: self.pacing.pacing()?,
            wait_for_subscriber: self.pacing.wait_for_subscriber()?,
            drain_timeout: self.pacing.drain_timeout()?,
        })
    }
}

/// `isfm tracker`: tracks until the dataset's end or ctrl-c.
pub fn run_cli(args: TrackerServiceArgs) -> anyhow::Result<()> {
    let config = args.config()?;
    isfm_bus::run_cli(&args.zenoh, SERVICE, |session, shutdown| async move {
        run(&session, config, shutdown).await
    })
}
