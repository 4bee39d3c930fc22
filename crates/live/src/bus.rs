//! The live view of a vehicle on the bus: subscribes to its `state`,
//! `points`, `groundtruth` and `metrics` and shows them, until shutdown. This is
//! what `isfm demo --live` and `isfm validator --live` run; it needs
//! nothing of the estimator but its topics, so it runs wherever the bus
//! reaches (a base station).

use crate::view::LiveView;
use isfm_bus::{Event, Events, HealthCounters, Shutdown, TypedSubscriber};
use isfm_proto::{topics, GroundTruth, MapPoints, Metrics, StateEstimate, VehicleId};
use nalgebra::Isometry3;

enum Input {
    State(StateEstimate),
    Points(MapPoints),
    Truth(GroundTruth),
    Metrics(Metrics),
}

/// Shows `vehicle`'s topics in `view` until `shutdown` or the session
/// closes. Ground truth is put in the estimator's world through
/// `world_from_groundtruth` where that is known (the demo knows it),
/// else shown in its own frame.
pub async fn show(
    session: &zenoh::Session,
    vehicle: &VehicleId,
    mut view: LiveView,
    world_from_groundtruth: Option<Isometry3<f64>>,
    shutdown: Shutdown,
) -> Result<LiveView, isfm_bus::BusError> {
    let counters = HealthCounters::new("live");
    let states =
        TypedSubscriber::<StateEstimate>::new(session, topics::state(vehicle), &counters).await?;
    let points = TypedSubscriber::<MapPoints>::new(session, topics::points(vehicle), &counters)
        .await?
        .validated();
    let truth =
        TypedSubscriber::<GroundTruth>::new(session, topics::groundtruth(vehicle), &counters)
            .await?
            .validated();
    let metrics =
        TypedSubscriber::<Metrics>::new(session, topics::metrics(vehicle), &counters).await?;
    let mut events = Events::new(shutdown)
        .input(states, |e| Input::State(e.payload))
        .input(points, |e| Input::Points(e.payload))
        .input(truth, |e| Input::Truth(e.payload))
        .input(metrics, |e| Input::Metrics(e.payload));
    while let Some(event) = events.next().await {
        match event {
            Event::Input(Input::State(s)) => view.state(&s),
            Event::Input(Input::Points(m)) => {
                view.points(m.stamp_ns, &isfm_logger::foxglove::cloud_of(&m));
            }
            Event::Input(Input::Truth(g)) => {
                if let Some(p) = g.world_from_body.to_nalgebra() {
                    match world_from_groundtruth {
                        Some(w) => view.groundtruth(g.stamp_ns, &(w * p), true),
                        None => view.groundtruth(g.stamp_ns, &p, false),
                    }
                }
            }
            Event::Input(Input::Metrics(m)) => view.metrics(&m),
            Event::Tick => {}
            Event::Stop => break,
        }
    }
    Ok(view)
}
