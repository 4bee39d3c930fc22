//! The low-latency prediction against the filter it runs ahead of.

mod common;

use common::{known, sim};
use isfm_filter::predictor::Predictor;
use isfm_filter::FilterConfig;
use isfm_offline::run::prepare;
use isfm_proto::state::cov_index as ci;
use isfm_proto::StateEstimate;
use isfm_sim::Scenario;
use nalgebra::Vector3;

fn pos(e: &StateEstimate) -> Vector3<f64> {
    Vector3::from(e.world_from_body.translation)
}

/// On `generic`, a prediction up to a frame interval past the filter's
/// last state (so without the frame the filter used meanwhile) agrees with
/// the filter's own state at the same stamp to within its σ.
#[test]
fn a_prediction_a_frame_ahead_agrees_with_the_filter() {
    let sim = sim(Scenario::Generic, 12.0, 3);
    let opts = known(&sim, FilterConfig::default());
    let mut filter = prepare(&sim, &opts).expect("a filter").filter;
    let mut pr = Predictor::new(filter.config().imu);
    let mut frames = sim.frames.iter().peekable();
    let (mut checked, mut worst_m, mut worst_sigmas, mut sum_sq) = (0, 0.0f64, 0.0f64, 0.0);
    for (k, s) in sim.imu.iter().enumerate() {
        while let Some(f) = frames.next_if(|f| filter.frame_time_ns(f) < s.stamp_ns) {
            filter.process_frame(f);
        }
        let predicted = pr.on_imu(s);
        assert!(filter.process_imu(s));
        let est = filter.estimate();
        // After the filter has settled: a new base every 10th sample.
        if s.stamp_ns < 3_000_000_000 {
            continue;
        }
        if let Some(p) = predicted {
            assert_eq!(p.stamp_ns, est.stamp_ns);
            let err = (pos(&p) - pos(&est)).norm();
            let sigma = (0..3)
                .map(|d| {
                    p.covariance
                        .get(ci::POSITION + d, ci::POSITION + d)
                        .unwrap_or(0.0)
                })
                .sum::<f64>()
                .sqrt();
            worst_m = worst_m.max(err);
            worst_sigmas = worst_sigmas.max(err / sigma);
            sum_sq += err * err;
            checked += 1;
        }
        if k % 10 == 0 {
            pr.set_base(est);
        }
    }
    let rms = (sum_sq / checked as f64).sqrt();
    println!("{checked} predictions: rms {rms:.2e} m, worst {worst_m:.2e} m = {worst_sigmas:.2} σ");
    assert!(checked > 1500, "checked {checked}");
    // Measured: rms 1.2 mm, worst 3.1 mm = 0.41 σ; the rest is what the
    // frame in between corrected. A sign or frame error costs centimetres.
    assert!(rms < 2e-3, "rms {rms} m");
    assert!(worst_sigmas < 1.0, "worst {worst_sigmas} σ");
}
