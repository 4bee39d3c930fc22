//! The filter against simulated truth.

mod common;

use common::*;
use isfm_estimator::FilterConfig;
use isfm_sim::Scenario;

#[test]
fn circle_vision_inertial_beats_inertial_only() {
    let s = sim(Scenario::Circle, 30.0, 1);
    let mut cfg = FilterConfig::default();
    known_gravity(&s, &mut cfg);
    let vi = run(&s, cfg.clone(), priors_from_truth(&s), true);
    print("vision-inertial", &vi);
    let io = run(&s, cfg, priors_from_truth(&s), false);
    print("inertial-only", &io);
    assert!(vi.final_position_error_m * 10.0 < io.final_position_error_m);
}

#[test]
#[ignore]
fn dev_trace() {
    let scen: Scenario = std::env::var("ISFM_SCEN")
        .unwrap_or("circle".into())
        .parse()
        .unwrap();
    let vision = std::env::var("ISFM_NOVISION").is_err();
    let mut sc = isfm_sim::SimConfig::new(scen, 20.0, 1);
    if std::env::var("ISFM_NOISELESS").is_ok() {
        sc.noiseless = true;
    }
    if std::env::var("ISFM_NOBIAS").is_ok() {
        sc = sc.without_bias();
    }
    let mut s = isfm_sim::simulate(&sc).unwrap();
    if let Ok(which) = std::env::var("ISFM_ADDNOISE") {
        let mut st = 12345u64;
        let mut u = move || {
            st = st.wrapping_add(0x9E3779B97F4A7C15);
            let mut z = st;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut gauss = move || {
            let (a, b) = (u().max(1e-300), u());
            (-2.0 * a.ln()).sqrt() * (2.0 * std::f64::consts::PI * b).cos()
        };
        for m in &mut s.imu {
            for d in 0..3 {
                if which.contains('g') {
                    m.gyro_rad_s[d] += 0.0024 * gauss();
                }
                if which.contains('a') {
                    m.accel_m_s2[d] += 0.028 * gauss();
                }
            }
        }
    }
    let mut cfg = FilterConfig::default();
    if let Ok(v) = std::env::var("ISFM_QJ") {
        cfg.jerk_random_walk = v.parse().unwrap();
    }
    if let Ok(v) = std::env::var("ISFM_QW") {
        cfg.angular_accel_random_walk = v.parse().unwrap();
    }
    known_gravity(&s, &mut cfg);
    let o = run(&s, cfg, priors_from_truth(&s), vision);
    print("trace", &o);
    let c = o.filter.covariance();
    let d: Vec<String> = (0..30)
        .map(|i| format!("{:.2e}", c[(i, i)].sqrt()))
        .collect();
    eprintln!("core σ: {}", d.join(" "));
    let e = o.filter.estimate();
    eprintln!(
        "bg {:?} ba {:?} acc {:?} v {:?}",
        e.gyro_bias_rad_s, e.accel_bias_m_s2, e.acceleration_world_m_s2, e.velocity_world_m_s
    );
}

#[test]
#[ignore]
fn dev_imu_stats() {
    let s = sim(Scenario::Still, 20.0, 1);
    let n = s.imu.len() as f64;
    for axis in 0..3 {
        let g: Vec<f64> = s.imu.iter().map(|m| m.gyro_rad_s[axis]).collect();
        let a: Vec<f64> = s.imu.iter().map(|m| m.accel_m_s2[axis]).collect();
        let mg = g.iter().sum::<f64>() / n;
        let ma = a.iter().sum::<f64>() / n;
        let sg = (g.iter().map(|x| (x - mg).powi(2)).sum::<f64>() / n).sqrt();
        let sa = (a.iter().map(|x| (x - ma).powi(2)).sum::<f64>() / n).sqrt();
        eprintln!("axis {axis}: gyro mean {mg:.5} sd {sg:.5}; accel mean {ma:.4} sd {sa:.4}; bias {:?} {:?}", s.groundtruth[0].gyro_bias_rad_s, s.groundtruth[0].accel_bias_m_s2);
    }
    eprintln!("gt0 {:?}", s.groundtruth[0]);
    eprintln!("gtN {:?}", s.groundtruth.last().unwrap());
}

#[test]
#[ignore]
fn dev_calib() {
    let scen: Scenario = std::env::var("ISFM_SCEN")
        .unwrap_or("generic".into())
        .parse()
        .unwrap();
    let dur: f64 = std::env::var("ISFM_DUR")
        .map(|v| v.parse().unwrap())
        .unwrap_or(60.0);
    let seed: u64 = std::env::var("ISFM_SEED")
        .map(|v| v.parse().unwrap())
        .unwrap_or(1);
    let s = sim(scen, dur, seed);
    let mut cfg = FilterConfig::default();
    if let Ok(v) = std::env::var("ISFM_CFG") {
        for kv in v.split(',') {
            let (k, x) = kv.split_once('=').unwrap();
            let x: f64 = x.parse().unwrap();
            match k {
                "px" => cfg.pixel_sigma_px = x,
                "minf" => cfg.min_track_frames = x as u32,
                "rho" => cfg.log_depth_sigma = x,
                "pts" => cfg.max_points = x as usize,
                "qj" => cfg.jerk_random_walk = x,
                "qw" => cfg.angular_accel_random_walk = x,
                "depth" => cfg.default_depth_m = x,
                "ransac" => cfg.ransac_threshold_px = x,
                "iter" => cfg.update_iterations = x as usize,
                _ => panic!("{k}"),
            }
        }
    }
    if std::env::var("ISFM_KNOWNG").is_ok() {
        known_gravity(&s, &mut cfg);
    }
    let mut priors = priors_from_truth(&s);
    if let Ok(v) = std::env::var("ISFM_PERTURB") {
        let (deg, m): (f64, f64) = {
            let mut it = v.split(',').map(|x| x.parse::<f64>().unwrap());
            (it.next().unwrap(), it.next().unwrap())
        };
        let axis = nalgebra::Vector3::new(0.3, -0.8, 0.5).normalize();
        let dir = nalgebra::Vector3::new(-0.6, 0.2, 0.77).normalize();
        for p in &mut priors {
            p.body_from_camera = nalgebra::Isometry3::from_parts(
                nalgebra::Translation3::from(p.body_from_camera.translation.vector + dir * m),
                nalgebra::UnitQuaternion::from_scaled_axis(axis * deg.to_radians())
                    * p.body_from_camera.rotation,
            );
            p.rotation_sigma_rad = (deg.to_radians() / 3f64.sqrt()).max(1e-3);
            p.translation_sigma_m = (m / 3f64.sqrt()).max(1e-3);
        }
    }
    let o = run(&s, cfg, priors, true);
    print("calib", &o);
}
