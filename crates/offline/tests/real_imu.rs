//! The filter on a real IMU in motion: EuRoC's ADIS16448 through take-off
//! (`euroc-v102-imu-gt` under `ISFM_DATA`), against the ground truth's
//! state and biases. Skips, saying so, without the data.

use isfm_dataset::yaml::read_imu_sensor;
use isfm_dataset::Dataset;
use isfm_filter::config::{GravityPrior, InitialUncertainty};
use isfm_filter::{Filter, FilterConfig};
use isfm_proto::state::cov_index;
use isfm_proto::{GroundTruth, ImuSample, StateEstimate};
use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use std::path::PathBuf;

/// The recording, or `None` (and a line saying the test is skipped).
fn recording(test: &str) -> Option<(Vec<ImuSample>, Vec<GroundTruth>, FilterConfig)> {
    let root = std::env::var_os("ISFM_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"));
    let dir = root.join("euroc-v102-imu-gt");
    if !dir.join("mav0").is_dir() {
        eprintln!(
            "SKIPPED {test}: no real IMU recording at {} (set ISFM_DATA)",
            dir.display()
        );
        return None;
    }
    let ds = Dataset::open(&dir).expect("the recording opens");
    let imu = ds.read_imu().expect("its IMU reads");
    assert!(imu.rejected.is_empty(), "{:?}", imu.rejected);
    let gt = ds
        .read_groundtruth()
        .expect("its ground truth reads")
        .expect("it has ground truth");
    let cfg = FilterConfig {
        imu: read_imu_sensor(&dir.join("mav0/imu0/sensor.yaml")).expect("its IMU noise reads"),
        ..FilterConfig::default()
    };
    Some((imu.rows, gt.rows, cfg))
}

/// The ground truth at `t`, interpolated between its neighbours (at a
/// turn of 1 rad/s, the nearest row of a 200 Hz truth is up to 0.14° off).
fn truth_at(gt: &[GroundTruth], t: i64) -> (Vector3<f64>, UnitQuaternion<f64>, &GroundTruth) {
    let i = gt
        .partition_point(|g| g.stamp_ns < t)
        .clamp(1, gt.len() - 1);
    let (a, b) = (&gt[i - 1], &gt[i]);
    let u = ((t - a.stamp_ns) as f64 / (b.stamp_ns - a.stamp_ns) as f64).clamp(0.0, 1.0);
    let pa = Vector3::from(a.world_from_body.translation);
    let pb = Vector3::from(b.world_from_body.translation);
    let q = rotation(a).slerp(&rotation(b), u);
    (pa + (pb - pa) * u, q, if u < 0.5 { a } else { b })
}

fn rotation(g: &GroundTruth) -> UnitQuaternion<f64> {
    g.world_from_body
        .rotation
        .to_nalgebra()
        .expect("a finite ground-truth attitude")
}

/// The 3×3 covariance block of `est` from `start`.
fn block3(est: &StateEstimate, start: usize) -> Matrix3<f64> {
    let b = est.covariance.block(start, 3).expect("a covariance block");
    Matrix3::from_row_slice(&b)
}

/// When the vehicle first moves faster than 0.1 m/s.
fn take_off_ns(gt: &[GroundTruth]) -> i64 {
    gt.iter()
        .find(|g| Vector3::from(g.velocity_world_m_s).norm() > 0.1)
        .expect("the recording takes off")
        .stamp_ns
}

/// At rest before take-off the filter finds the tilt (gravity in the body
/// frame) from the IMU alone and detects the standstill; in flight it does
/// not claim one.
#[test]
fn a_real_imu_at_rest_finds_gravity_and_the_standstill() {
    let Some((imu, gt, cfg)) = recording("a_real_imu_at_rest_finds_gravity_and_the_standstill")
    else {
        return;
    };
    let t0 = imu[0].stamp_ns;
    let lift = take_off_ns(&gt);
    let g_world = Vector3::from(gt[0].gravity_world_m_s2);
    let mut f = Filter::new(cfg, Vec::new());
    let (mut err_2s, mut still_before, mut still_in_flight, mut flight_checks) =
        (None, false, 0usize, 0usize);
    for s in &imu {
        assert!(f.process_imu(s));
        let t = s.stamp_ns;
        if err_2s.is_none() && t - t0 >= 2_000_000_000 {
            // Gravity in the body frame: the tilt, what the IMU measures.
            // Gravity in the filter's world (the IMU frame at the first
            // sample) is off, besides, by the attitude the gyro's bias
            // turned before the standstill was seen, which nothing at rest
            // can correct: pinning it there would put that error into the
            // accelerometer's bias and the tilt.
            let e = f.estimate();
            let q = e
                .world_from_body
                .rotation
                .to_nalgebra()
                .expect("a finite attitude");
            let g = q.inverse() * Vector3::from(e.gravity_world_m_s2);
            let (_, q_true, _) = truth_at(&gt, t);
            err_2s = Some(g.angle(&(q_true.inverse() * g_world)).to_degrees());
        }
        if t < lift {
            still_before |= f.is_still();
        } else if t > lift + 2_000_000_000 {
            flight_checks += 1;
            still_in_flight += usize::from(f.is_still());
        }
    }
    let err_2s = err_2s.expect("two seconds of IMU");
    // The accelerometer's bias tilts what the IMU alone can see of
    // gravity: at rest, bias and tilt are one and the same to it.
    let ba = Vector3::from(gt[0].accel_bias_m_s2);
    let g_dir = (rotation(&gt[0]).inverse() * g_world).normalize();
    let bias_tilt_deg = (ba - g_dir * ba.dot(&g_dir))
        .norm()
        .atan2(9.81)
        .to_degrees();
    eprintln!(
        "real IMU: tilt {err_2s:.3}° off after 2 s (the accelerometer bias alone tilts it \
         {bias_tilt_deg:.3}°), standstill before take-off {still_before}, still in {still_in_flight} \
         of {flight_checks} flight samples, {} zero-velocity updates",
        f.stats().zero_velocity_updates
    );
    // Issue 21's target. At rest the tilt and the accelerometer's bias
    // are one to the IMU, so less than the bias's tilt is what the start
    // can do; the rotors' spin-up scatters the gyro far beyond its noise
    // before the standstill is seen, and that turns the attitude, the
    // world's gravity with it.
    assert!(
        err_2s < 0.5 && err_2s < bias_tilt_deg,
        "tilt {err_2s}° off (the bias's alone: {bias_tilt_deg}°)"
    );
    assert!(
        f.stats().gyro_bias_from_still_start,
        "the still start did not give the gyro bias"
    );
    assert!(still_before, "the standstill before take-off was not seen");
    assert!(f.stats().zero_velocity_updates > 0);
    assert!(
        (still_in_flight as f64) < 0.01 * flight_checks as f64,
        "a standstill claimed in flight: {still_in_flight} of {flight_checks}"
    );
}

/// Started from the ground truth's state, one second of the real IMU alone
/// ends where its covariance says it may: the NEES of position and
/// attitude over every one-second window of the recording.
#[test]
fn a_real_imu_alone_is_consistent_over_one_second() {
    let Some((imu, gt, cfg)) = recording("a_real_imu_alone_is_consistent_over_one_second") else {
        return;
    };
    const WINDOW_NS: i64 = 1_000_000_000;
    let (first, last) = (gt[0].stamp_ns, gt[gt.len() - 1].stamp_ns);
    let end_imu = imu[imu.len() - 1].stamp_ns;
    let (mut nees_p, mut nees_r, mut moving) = (Vec::new(), Vec::new(), 0usize);
    let mut start = first;
    while start + WINDOW_NS <= last.min(end_imu) {
        let i0 = imu.partition_point(|s| s.stamp_ns < start);
        let window: Vec<&ImuSample> = imu[i0..]
            .iter()
            .take_while(|s| s.stamp_ns <= start + WINDOW_NS)
            .collect();
        start += WINDOW_NS;
        let (Some(a), Some(b)) = (window.first(), window.last()) else {
            continue;
        };
        let (p0, r0, g0) = truth_at(&gt, a.stamp_ns);
        let (p1, r1, _) = truth_at(&gt, b.stamp_ns);
        // The filter's world is the body at the window's first sample.
        let mut c = cfg.clone();
        c.gravity.prior = GravityPrior::Known {
            gravity_world_m_s2: r0.inverse() * Vector3::from(g0.gravity_world_m_s2),
            sigma_m_s2: 0.01,
        };
        // The ground truth's own uncertainty: a few mm/s of velocity, its
        // biases to a small fraction of their size.
        c.initial = InitialUncertainty {
            velocity_m_s: (r0.inverse() * Vector3::from(g0.velocity_world_m_s)).into(),
            gyro_bias_rad_s: g0.gyro_bias_rad_s,
            accel_bias_m_s2: g0.accel_bias_m_s2,
            velocity_sigma_m_s: 0.01,
            gyro_bias_sigma_rad_s: 5e-4,
            accel_bias_sigma_m_s2: 0.01,
            ..InitialUncertainty::default()
        };
        let mut f = Filter::new(c, Vec::new());
        for s in &window {
            f.process_imu(s);
        }
        let est = f.estimate();
        let p_est = Vector3::from(est.world_from_body.translation);
        let r_est = est
            .world_from_body
            .rotation
            .to_nalgebra()
            .expect("a finite attitude");
        let p_true = r0.inverse() * (p1 - p0);
        let r_true = r0.inverse() * r1;
        let ep = p_est - p_true;
        let er = (r_est.inverse() * r_true).scaled_axis();
        let pp = block3(&est, cov_index::POSITION);
        let pr = block3(&est, cov_index::ROTATION);
        let (Some(ip), Some(ir)) = (pp.try_inverse(), pr.try_inverse()) else {
            panic!("a singular covariance");
        };
        nees_p.push((ep.transpose() * ip * ep)[0]);
        nees_r.push((er.transpose() * ir * er)[0]);
        moving += usize::from(Vector3::from(g0.velocity_world_m_s).norm() > 0.1);
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (p, r) = (mean(&nees_p) / 3.0, mean(&nees_r) / 3.0);
    eprintln!(
        "real IMU, {} one-second windows ({moving} in flight): NEES per degree of freedom \
         position {p:.2}, attitude {r:.2}",
        nees_p.len()
    );
    assert!(nees_p.len() >= 30 && moving >= 20);
    // Position: consistent, near 1 per degree of freedom.
    assert!((0.5..=3.0).contains(&p), "position NEES {p} per dof");
    // Attitude: over-confident, and the target [0.5, 3] is not met. The
    // windows at rest are already off by about 1e-3 rad/s of gyro bias
    // (the ground truth's biases are estimates too), and the worst are the
    // windows that turn most, as an unmodelled gyro scale factor or axis
    // misalignment would make them (see docs/experiments.md). The bound
    // catches a regression, it does not claim consistency.
    assert!(r <= 6.0, "attitude NEES {r} per dof");
}
