//! The simulator checked against physics, not shapes: the IMU integrates
//! back to the trajectory, the features are the projections of the true
//! points, the noise has the configured densities, and runs are
//! reproducible.

use isfm_dataset::euroc;
use isfm_proto::GroundTruth;
use isfm_sim::vision::project_point;
use isfm_sim::{simulate, write_dataset, Scenario, SimConfig, SimOutput};
use nalgebra::{Isometry3, Quaternion, UnitQuaternion, Vector3};
use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

fn pose(g: &GroundTruth) -> Isometry3<f64> {
    g.world_from_body.to_nalgebra().expect("finite pose")
}

/// Integrates bias-corrected IMU samples from the true initial state with
/// RK4 over steps of `stride` samples: stride 1 interpolates the readings
/// linearly for the midpoint; stride 2 takes the middle sample itself (exact,
/// for a run at twice the rate). Returns the largest position error
/// against the ground truth.
fn integrate_max_error(sim: &SimOutput, stride: usize) -> f64 {
    let gt = &sim.groundtruth;
    let g = Vector3::from(sim.gravity_world_m_s2);
    let reading = |k: usize| {
        let m = &sim.imu[k];
        let w = Vector3::from(m.gyro_rad_s) - Vector3::from(gt[k].gyro_bias_rad_s);
        let f = Vector3::from(m.accel_m_s2) - Vector3::from(gt[k].accel_bias_m_s2);
        (w, f)
    };
    let mut q = gt[0]
        .world_from_body
        .rotation
        .to_nalgebra()
        .unwrap()
        .into_inner();
    let mut v = Vector3::from(gt[0].velocity_world_m_s);
    let mut p = Vector3::from(gt[0].world_from_body.translation);
    // d/dt (q, v, p) at a reading.
    let deriv = |q: &Quaternion<f64>, v: &Vector3<f64>, w: &Vector3<f64>, f: &Vector3<f64>| {
        let qd = q * Quaternion::from_imag(*w) * 0.5;
        let r = UnitQuaternion::new_normalize(*q);
        (qd, r * f + g, *v)
    };
    let mut worst: f64 = 0.0;
    for k in (0..gt.len() - stride).step_by(stride) {
        let dt = (gt[k + stride].stamp_ns - gt[k].stamp_ns) as f64 * 1e-9;
        let (w0, f0) = reading(k);
        let (w1, f1) = reading(k + stride);
        let (wm, fm) = if stride == 2 {
            reading(k + 1)
        } else {
            ((w0 + w1) * 0.5, (f0 + f1) * 0.5)
        };
        let (k1q, k1v, k1p) = deriv(&q, &v, &w0, &f0);
        let (k2q, k2v, k2p) = deriv(&(q + k1q * (dt / 2.0)), &(v + k1v * (dt / 2.0)), &wm, &fm);
        let (k3q, k3v, k3p) = deriv(&(q + k2q * (dt / 2.0)), &(v + k2v * (dt / 2.0)), &wm, &fm);
        let (k4q, k4v, k4p) = deriv(&(q + k3q * dt), &(v + k3v * dt), &w1, &f1);
        q += (k1q + k2q * 2.0 + k3q * 2.0 + k4q) * (dt / 6.0);
        q /= q.norm();
        v += (k1v + k2v * 2.0 + k3v * 2.0 + k4v) * (dt / 6.0);
        p += (k1p + k2p * 2.0 + k3p * 2.0 + k4p) * (dt / 6.0);
        let e = (p - Vector3::from(gt[k + stride].world_from_body.translation)).norm();
        worst = worst.max(e);
    }
    worst
}

#[test]
fn noiseless_imu_integrates_back_to_the_circle() {
    // At the default 200 Hz, readings interpolated between samples.
    let mut c = SimConfig::new(Scenario::Circle, 60.0, 3);
    c.noiseless = true;
    let sim = simulate(&c).unwrap();
    let err = integrate_max_error(&sim, 1);
    eprintln!("circle: worst position error over 60 s = {err:.2e} m");
    assert!(err < 0.01, "{err} m");
}

#[test]
fn noiseless_imu_integrates_back_to_the_generic_motion() {
    // Faster rotation about all axes: linear interpolation of 200 Hz
    // readings costs centimetres here, so sample at 400 Hz and step over
    // pairs (RK4 at 200 Hz with the true midpoint readings).
    let mut c = SimConfig::new(Scenario::Generic, 60.0, 4);
    c.noiseless = true;
    c.imu_rate_hz = 400.0;
    let sim = simulate(&c).unwrap();
    let err = integrate_max_error(&sim, 2);
    eprintln!("generic: worst position error over 60 s = {err:.2e} m");
    assert!(err < 0.01, "{err} m");
}

/// The ground-truth row at a camera stamp (cameras tick on IMU samples).
fn gt_at(sim: &SimOutput, stamp: i64) -> &GroundTruth {
    sim.groundtruth_at(stamp)
        .expect("camera stamp on an IMU stamp")
}

#[test]
fn noiseless_features_are_the_projections_of_the_true_points() {
    for scenario in [Scenario::Generic, Scenario::Circle] {
        let mut c = SimConfig::new(scenario, 10.0, 5).with_stereo();
        c.noiseless = true;
        let sim = simulate(&c).unwrap();
        let mut checked = 0;
        for fr in &sim.frames {
            let wb = pose(gt_at(&sim, fr.stamp_ns));
            let cam = &sim.cameras[fr.camera as usize];
            for f in &fr.features {
                let pid = sim.track_points[&f.track_id].expect("no outliers asked for");
                let p = &sim.points[pid as usize];
                assert_eq!(p.id, pid);
                let px = project_point(cam, &wb, &p.world_m).expect("in front");
                let e = ((px[0] - f.pixel[0]).powi(2) + (px[1] - f.pixel[1]).powi(2)).sqrt();
                assert!(e < 1e-6, "{e} px");
                let back = cam.intrinsics.normalized_to_pixel(f.normalized);
                assert!((back[0] - f.pixel[0]).abs() < 1e-6 && (back[1] - f.pixel[1]).abs() < 1e-6);
                checked += 1;
            }
        }
        assert!(checked > 10_000, "{checked}");
    }
}

#[test]
fn matched_cameras_see_what_the_first_tracks_under_its_ids() {
    let mut c = SimConfig::new(Scenario::Generic, 10.0, 5).with_stereo();
    c.matched_cameras = true;
    c.noiseless = true;
    let sim = simulate(&c).unwrap();
    let (mut matched, mut first) = (0, 0);
    for pair in sim.frames.chunks(2) {
        let [f0, f1] = pair else {
            panic!("two cameras")
        };
        assert_eq!((f0.camera, f1.camera, f0.stamp_ns), (0, 1, f1.stamp_ns));
        let ids0: std::collections::HashSet<u64> = f0.features.iter().map(|f| f.track_id).collect();
        let wb = pose(gt_at(&sim, f1.stamp_ns));
        for f in &f1.features {
            assert!(ids0.contains(&f.track_id), "an id the first camera lacks");
            // The same point, through the second camera.
            let pid = sim.track_points[&f.track_id].expect("no outliers asked for");
            let px = project_point(&sim.cameras[1], &wb, &sim.points[pid as usize].world_m)
                .expect("in front");
            assert!((px[0] - f.pixel[0]).abs() < 1e-6 && (px[1] - f.pixel[1]).abs() < 1e-6);
        }
        matched += f1.features.len();
        first += f0.features.len();
    }
    // The pair overlaps: most of what the first tracks, the second sees.
    assert!(matched * 2 > first, "{matched} of {first}");
}

fn std_of(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let m = xs.iter().sum::<f64>() / n;
    let v = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0);
    (m, v.sqrt())
}

#[test]
fn imu_noise_and_bias_walk_have_the_configured_densities() {
    // Generic motion, so that the check includes the rotation of gravity
    // into the body frame; 100 s gives 60 000 draws per quantity (σ of
    // the σ estimate ≈ 0.3 %).
    let c = SimConfig::new(Scenario::Generic, 100.0, 6);
    let sim = simulate(&c).unwrap();
    let m = isfm_sim::motion(&c).unwrap();
    let rate = c.imu_rate_hz;
    let (mut gw, mut aw, mut gb, mut ab) = (vec![], vec![], vec![], vec![]);
    for (k, (s, g)) in sim.imu.iter().zip(&sim.groundtruth).enumerate() {
        let t = (s.stamp_ns - sim.imu[0].stamp_ns) as f64 * 1e-9;
        let kin = m.eval(t);
        let f_true =
            kin.rotation.inverse() * (kin.acceleration - Vector3::from(sim.gravity_world_m_s2));
        for i in 0..3 {
            gw.push(s.gyro_rad_s[i] - kin.angular_velocity_body[i] - g.gyro_bias_rad_s[i]);
            aw.push(s.accel_m_s2[i] - f_true[i] - g.accel_bias_m_s2[i]);
            if k > 0 {
                let p = &sim.groundtruth[k - 1];
                gb.push(g.gyro_bias_rad_s[i] - p.gyro_bias_rad_s[i]);
                ab.push(g.accel_bias_m_s2[i] - p.accel_bias_m_s2[i]);
            }
        }
    }
    let n = &c.noise;
    for (name, xs, want) in [
        ("gyro white", &gw, n.gyro_noise_density * rate.sqrt()),
        ("accel white", &aw, n.accel_noise_density * rate.sqrt()),
        ("gyro walk", &gb, n.gyro_random_walk / rate.sqrt()),
        ("accel walk", &ab, n.accel_random_walk / rate.sqrt()),
    ] {
        let (mean, sd) = std_of(xs);
        eprintln!("{name}: σ {sd:.4e} (configured {want:.4e}), mean {mean:.1e}");
        assert!((sd / want - 1.0).abs() < 0.02, "{name}: {sd} vs {want}");
        assert!(
            mean.abs() < 5.0 * want / (xs.len() as f64).sqrt(),
            "{name} mean {mean}"
        );
    }
    // The starting biases are the configured ones.
    assert_eq!(sim.groundtruth[0].gyro_bias_rad_s, c.gyro_bias_rad_s);
    assert_eq!(sim.groundtruth[0].accel_bias_m_s2, c.accel_bias_m_s2);
    let bg = Vector3::from(c.gyro_bias_rad_s).norm();
    let ba = Vector3::from(c.accel_bias_m_s2).norm();
    assert!(bg > 1e-4 && bg < 0.02 && ba > 1e-3 && ba < 0.2, "{bg} {ba}");
}

#[test]
fn pixel_noise_has_the_configured_sigma() {
    let c = SimConfig::new(Scenario::Generic, 20.0, 7);
    let sim = simulate(&c).unwrap();
    let mut d = Vec::new();
    for fr in &sim.frames {
        let wb = pose(gt_at(&sim, fr.stamp_ns));
        for f in &fr.features {
            let p = &sim.points[sim.track_points[&f.track_id].unwrap() as usize];
            let px = project_point(&sim.cameras[0], &wb, &p.world_m).unwrap();
            d.push(f.pixel[0] - px[0]);
            d.push(f.pixel[1] - px[1]);
            // The normalised coordinates are those of the noisy pixel.
            let back = sim.cameras[0].intrinsics.normalized_to_pixel(f.normalized);
            assert!((back[0] - f.pixel[0]).abs() < 1e-6);
        }
    }
    let (mean, sd) = std_of(&d);
    eprintln!(
        "pixel noise σ {sd:.4} px over {} draws, mean {mean:.1e}",
        d.len()
    );
    assert!((sd / c.pixel_sigma_px - 1.0).abs() < 0.02, "{sd}");
    assert!(mean.abs() < 0.01);
}

#[test]
fn every_scenario_sees_enough_points_and_tracks_behave() {
    for scenario in [
        Scenario::Circle,
        Scenario::Generic,
        Scenario::Planar,
        Scenario::Cruise,
        Scenario::Rotation,
        Scenario::Still,
    ] {
        let c = SimConfig::new(scenario.clone(), 60.0, 8);
        let sim = simulate(&c).unwrap();
        let s = &sim.stats;
        eprintln!("{scenario}: {s:?}, {} points", sim.points.len());
        assert!(s.visible_min >= 100, "{scenario}: {s:?}");
        assert!(s.features_min >= 50, "{scenario}: {s:?}");
        assert!(s.mean_track_len > 10.0, "{scenario}: {s:?}");
        check_tracks(&sim);
    }
}

/// Ids unique within a frame and across cameras, and a point is
/// re-tracked under new ids only.
fn check_tracks(sim: &SimOutput) {
    let mut camera_of: HashMap<u64, u8> = HashMap::new();
    let mut last_frame: HashMap<(u8, u64), usize> = HashMap::new();
    let mut point_tracks: HashMap<u64, HashSet<u64>> = HashMap::new();
    for (i, fr) in sim.frames.iter().enumerate() {
        let mut ids = HashSet::new();
        for f in &fr.features {
            assert!(ids.insert(f.track_id), "track twice in a frame");
            assert_eq!(*camera_of.entry(f.track_id).or_insert(fr.camera), fr.camera);
            last_frame.insert((fr.camera, f.track_id), i);
            if let Some(Some(p)) = sim.track_points.get(&f.track_id) {
                point_tracks.entry(*p).or_default().insert(f.track_id);
            }
        }
    }
    // Every track seen is in the map (a track whose first pixel fell out
    // of the image may be in the map and never seen).
    assert!(camera_of.keys().all(|id| sim.track_points.contains_key(id)));
    assert!(camera_of.len() * 100 >= sim.track_points.len() * 99);
    // Some points are tracked more than once (after a track ended).
    assert!(point_tracks.values().any(|t| t.len() > 1));
}

#[test]
fn outlier_tracks_follow_no_point_and_have_the_asked_fraction() {
    let mut c = SimConfig::new(Scenario::Generic, 30.0, 9);
    c.outlier_fraction = 0.2;
    let sim = simulate(&c).unwrap();
    let s = &sim.stats;
    let frac = s.outlier_tracks as f64 / s.tracks as f64;
    assert!((frac - 0.2).abs() < 0.03, "{frac}");
    assert_eq!(
        sim.track_points.values().filter(|p| p.is_none()).count(),
        s.outlier_tracks
    );
    // An outlier track's pixels, after a few frames, no longer match the
    // point it started on by any small error: measure against every
    // point's projection at its last frame.
    let mut last: HashMap<u64, (usize, [f64; 2], usize)> = HashMap::new();
    for (i, fr) in sim.frames.iter().enumerate() {
        for f in &fr.features {
            let e = last.entry(f.track_id).or_insert((i, f.pixel, 0));
            *e = (i, f.pixel, e.2 + 1);
        }
    }
    let (mut far, mut long) = (0, 0);
    for (id, (i, px, len)) in &last {
        if sim.track_points[id].is_some() || *len < 15 {
            continue;
        }
        long += 1;
        let wb = pose(gt_at(&sim, sim.frames[*i].stamp_ns));
        // Distance to the nearest projected point: a drifting or stuck
        // track sits between points; a swapped one sits on another point
        // (counted as consistent here, but its id has no point).
        let nearest = sim
            .points
            .iter()
            .filter_map(|p| project_point(&sim.cameras[0], &wb, &p.world_m))
            .map(|q| ((q[0] - px[0]).powi(2) + (q[1] - px[1]).powi(2)).sqrt())
            .fold(f64::INFINITY, f64::min);
        if nearest > 2.0 {
            far += 1;
        }
    }
    assert!(
        long > 20 && far * 3 > long,
        "{far} of {long} long outlier tracks off any point"
    );
}

#[test]
fn a_dropout_has_no_features_and_tracks_restart_with_new_ids() {
    let mut c = SimConfig::new(Scenario::Circle, 20.0, 10);
    c.dropouts = vec![(8.0, 2.0)];
    let sim = simulate(&c).unwrap();
    let t = |fr: &isfm_proto::FeatureFrame| fr.stamp_ns as f64 * 1e-9;
    let before: HashSet<u64> = sim
        .frames
        .iter()
        .filter(|f| t(f) < 8.0)
        .flat_map(|f| f.features.iter().map(|x| x.track_id))
        .collect();
    for fr in &sim.frames {
        let ft = t(fr);
        if (8.0..10.0).contains(&ft) {
            assert!(fr.features.is_empty(), "features at {ft}");
        } else if ft >= 10.0 {
            assert!(fr.features.iter().all(|x| !before.contains(&x.track_id)));
        }
    }
    let after = sim
        .frames
        .iter()
        .filter(|f| t(f) >= 10.5)
        .map(|f| f.features.len())
        .min();
    assert!(after.unwrap() >= 50, "{after:?}");
}

fn files(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((
                    p.strip_prefix(dir).unwrap().to_owned(),
                    std::fs::read(&p).unwrap(),
                ));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn same_seed_same_bytes_other_seed_other_data_and_files_read_back() {
    let run = |seed| {
        let mut c = SimConfig::new(Scenario::Generic, 6.0, seed).with_stereo();
        c.outlier_fraction = 0.1;
        c.dropouts = vec![(3.0, 0.5)];
        let dir = tempfile::tempdir().unwrap();
        let sim = simulate(&c).unwrap();
        write_dataset(dir.path(), &sim).unwrap();
        (dir, sim)
    };
    let (a, sim) = run(11);
    let (b, _) = run(11);
    let (c, _) = run(12);
    let (fa, fb, fc) = (files(a.path()), files(b.path()), files(c.path()));
    assert!(
        fa.len() >= 12,
        "{:?}",
        fa.iter().map(|f| &f.0).collect::<Vec<_>>()
    );
    assert_eq!(fa, fb);
    for name in [
        "mav0/imu0/data.csv",
        "mav0/cam0/features.csv",
        "mav0/points0/data.csv",
    ] {
        let get =
            |f: &[(PathBuf, Vec<u8>)]| f.iter().find(|x| x.0 == Path::new(name)).unwrap().1.clone();
        assert_ne!(get(&fa), get(&fc), "{name} same for two seeds");
    }

    // The files say what the memory says.
    let ds = isfm_dataset::Dataset::open(a.path()).unwrap();
    assert_eq!(ds.cameras.len(), 2);
    for (n, cam) in &ds.cameras {
        let truth = &sim.cameras[*n as usize];
        assert_eq!(cam.intrinsics, truth.intrinsics);
        let d = cam.body_from_camera.inverse() * truth.body_from_camera;
        assert!(d.translation.vector.norm() < 1e-12 && d.rotation.angle() < 1e-9);
        let feats = ds.read_features(*n).unwrap();
        assert!(feats.rejected.is_empty());
        let mem: Vec<_> = sim
            .frames
            .iter()
            .filter(|f| f.camera == *n && !f.features.is_empty())
            .collect();
        assert_eq!(feats.rows.len(), mem.len());
        for (r, m) in feats.rows.iter().zip(mem) {
            assert_eq!(r.stamp_ns, m.stamp_ns);
            for (x, y) in r.features.iter().zip(&m.features) {
                assert_eq!((x.track_id, x.pixel), (y.track_id, y.pixel));
                assert!((x.normalized[0] - y.normalized[0]).abs() < 1e-9);
            }
        }
        let tracks = euroc::read_tracks(&ds.tracks_csv(*n)).unwrap();
        assert!(tracks.rejected.is_empty());
        for t in &tracks.rows {
            assert_eq!(sim.track_points[&t.track_id], t.point_id);
        }
    }
    let imu = ds.read_imu().unwrap();
    assert_eq!(imu.rows, sim.imu);
    let gt = ds.read_groundtruth().unwrap().unwrap();
    assert_eq!(gt.rows.len(), sim.groundtruth.len());
    for (r, m) in gt.rows.iter().zip(&sim.groundtruth) {
        // The reader renormalises the quaternion: equal to the last bits.
        let d = pose(r).inverse() * pose(m);
        assert!(d.translation.vector.norm() < 1e-12 && d.rotation.angle() < 1e-12);
        assert_eq!(r.velocity_world_m_s, m.velocity_world_m_s);
        assert_eq!(r.accel_bias_m_s2, m.accel_bias_m_s2);
    }
    assert_eq!(ds.imu_noise.unwrap(), sim.noise);
    let pts = euroc::read_points(&ds.points_csv()).unwrap();
    assert_eq!(pts.rows, sim.points);
    let tum = isfm_dataset::tum::read(&a.path().join("groundtruth.tum")).unwrap();
    assert_eq!(tum.rows.len(), sim.groundtruth.len());
}

fn shared_trajectories() -> Option<PathBuf> {
    let data = std::env::var("ISFM_DATA").unwrap_or_else(|_| "../../../shared/data".into());
    let dir = Path::new(&data).join("trajectories");
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!("skipping: {} not found (set ISFM_DATA)", dir.display());
        None
    }
}

#[test]
fn real_trajectories_are_followed_through_their_poses() {
    let Some(dir) = shared_trajectories() else {
        return;
    };
    for name in ["tum_corridor1_512_16_okvis.txt", "udel_gore.txt"] {
        let path = dir.join(name);
        let poses = isfm_dataset::tum::read(&path).unwrap();
        let spline = isfm_sim::spline::Se3Spline::from_tum(&path).unwrap();
        for p in &poses.rows {
            let k = spline.eval((p.stamp_ns - poses.rows[0].stamp_ns) as f64 * 1e-9);
            assert!((k.position - p.world_from_body.translation.vector).norm() < 1e-9);
            assert!(k.rotation.angle_to(&p.world_from_body.rotation) < 1e-9);
        }
        // Simulate 30 s: the IMU integrates back, points are visible.
        let mut c = SimConfig::new(Scenario::Trajectory(path.clone()), 30.0, 13);
        c.noiseless = true;
        c.imu_rate_hz = 400.0;
        let sim = simulate(&c).unwrap();
        assert_eq!(sim.groundtruth[0].stamp_ns, poses.rows[0].stamp_ns);
        let err = integrate_max_error(&sim, 2);
        let s = &sim.stats;
        eprintln!("{name}: IMU integration error over 30 s {err:.2e} m; {s:?}");
        assert!(err < 0.05, "{name}: {err}");
        assert!(s.visible_min >= 100, "{name}: {s:?}");
        let max_w = sim
            .groundtruth
            .iter()
            .map(|g| Vector3::from(g.angular_velocity_body_rad_s).norm())
            .fold(0.0, f64::max);
        assert!(max_w < 15.0, "{name}: ω up to {max_w} rad/s");
    }
}

#[test]
fn the_circle_camera_is_two_metres_up_looking_down_at_the_centre() {
    let c = SimConfig::new(Scenario::Circle, 30.0, 14);
    let m = isfm_sim::motion(&c).unwrap();
    let cam = &c.cameras[0];
    for t in [0.0, 5.0, 12.0, 25.0] {
        let k = m.eval(t);
        let wb = Isometry3::from_parts(k.position.into(), k.rotation);
        let wc = wb * cam.body_from_camera;
        let centre = wc.translation.vector;
        assert!(
            (centre.z - k.position.z - 2.0).abs() < 1e-12,
            "2 m above the IMU"
        );
        let axis = wc.rotation * Vector3::z();
        // Horizontally toward the circle's centre (the world origin), not
        // along the heading.
        let to_centre = -centre.xy().normalize();
        let horiz = axis.xy().normalize();
        assert!(
            (horiz - to_centre).norm() < 1e-9,
            "t={t}: {horiz} vs {to_centre}"
        );
        assert!(axis.xy().normalize().dot(&k.velocity.xy()).abs() < 1e-9);
        let down = (-axis.z).asin().to_degrees();
        assert!(
            (down - isfm_sim::CIRCLE_CAMERA_TILT_DEG).abs() < 1e-9,
            "{down}°"
        );
    }
}

#[test]
fn the_real_trajectory_splines_have_consistent_derivatives() {
    let Some(dir) = shared_trajectories() else {
        return;
    };
    for name in ["tum_corridor1_512_16_okvis.txt", "udel_gore.txt"] {
        let s = isfm_sim::spline::Se3Spline::from_tum(&dir.join(name)).unwrap();
        let h = 1e-6;
        let (mut max_w, mut max_a): (f64, f64) = (0.0, 0.0);
        for i in 0..20_000 {
            let t = s.duration_s() * (i as f64 + 0.5) / 20_000.0;
            let (a, m, b) = (s.eval(t - h), s.eval(t), s.eval(t + h));
            let v = (b.position - a.position) / (2.0 * h);
            assert!(
                (v - m.velocity).norm() < 1e-5 * (1.0 + m.velocity.norm()),
                "{name} v at {t}"
            );
            let w = (a.rotation.inverse() * b.rotation).scaled_axis() / (2.0 * h);
            let ew = (w - m.angular_velocity_body).norm();
            assert!(ew < 1e-5 * (1.0 + w.norm()), "{name} ω at {t}: {ew}");
            max_w = max_w.max(m.angular_velocity_body.norm());
            max_a = max_a.max(m.acceleration.norm());
        }
        eprintln!("{name}: spline |ω| up to {max_w:.2} rad/s, |a| up to {max_a:.1} m/s²");
        // Hand-held motion: fast, but physical. (The corridor file's
        // peak, 27 m/s² at t ≈ 250 s, is jitter in the recorded estimate
        // itself: a 1.3 → 1.95 → 1.3 m/s step over two samples, which any
        // curve through the poses must follow.)
        assert!(max_w < 10.0 && max_a < 40.0, "{name}: {max_w} {max_a}");
    }
}

/// The simulated accelerometer on a real flight's ground truth against the
/// real one (`euroc-v102-imu-gt`: EuRoC V1_02's ADIS16448 and its ground
/// truth at 200 Hz), over the last 25 s of the recording, in flight.
/// Through the recorded poses the simulated readings are rougher than the
/// real ones (the ground truth's millimetres of noise, differenced twice);
/// low-passed at the default, no rougher, and the same below a few hertz.
#[test]
fn a_simulated_flight_is_no_rougher_than_the_real_imu_on_it() {
    let data = std::env::var("ISFM_DATA").unwrap_or_else(|_| "../../../shared/data".into());
    let dir = Path::new(&data).join("euroc-v102-imu-gt");
    if !dir.join("mav0").is_dir() {
        eprintln!("SKIPPED: {} not found (set ISFM_DATA)", dir.display());
        return;
    }
    let ds = euroc::Dataset::open(&dir).unwrap();
    let real = ds.read_imu().unwrap().rows;
    let gt = ds.read_groundtruth().unwrap().unwrap().rows;
    let poses: Vec<isfm_dataset::tum::StampedPose> = gt
        .iter()
        .map(|g| isfm_dataset::tum::StampedPose {
            stamp_ns: g.stamp_ns,
            world_from_body: pose(g),
        })
        .collect();
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("v102.tum");
    isfm_dataset::tum::write(&path, &poses).unwrap();
    let end = real
        .last()
        .unwrap()
        .stamp_ns
        .min(gt.last().unwrap().stamp_ns);
    let from = end - 25_000_000_000;
    // The real readings less the ground truth's biases, at the real
    // stamps; the simulated ones (noiseless, unbiased) at the same.
    let bias_at = |t: i64| {
        let i = gt.partition_point(|g| g.stamp_ns < t).min(gt.len() - 1);
        Vector3::from(gt[i].accel_bias_m_s2)
    };
    let real: Vec<(i64, Vector3<f64>)> = real
        .iter()
        .filter(|s| (from..=end).contains(&s.stamp_ns))
        .map(|s| {
            (
                s.stamp_ns,
                Vector3::from(s.accel_m_s2) - bias_at(s.stamp_ns),
            )
        })
        .collect();
    let simulated = |lowpass_hz: f64| -> Vec<Vector3<f64>> {
        let start_s = (from - gt[0].stamp_ns) as f64 * 1e-9 - 1.0;
        let mut c = SimConfig::new(Scenario::Trajectory(path.clone()), 27.0, 1).without_bias();
        c.noiseless = true;
        c.start_s = start_s;
        c.trajectory_lowpass_hz = lowpass_hz;
        let sim = simulate(&c).unwrap();
        let at: HashMap<i64, Vector3<f64>> = sim
            .imu
            .iter()
            .map(|s| (s.stamp_ns, Vector3::from(s.accel_m_s2)))
            .collect();
        // The simulator samples at the ground truth's stamps, which are
        // the IMU's to within a microsecond.
        real.iter()
            .map(|(t, _)| {
                let k = (t - sim.imu[0].stamp_ns + 2_500_000) / 5_000_000;
                let s = sim.imu[k.clamp(0, sim.imu.len() as i64 - 1) as usize];
                assert!((s.stamp_ns - t).abs() < 100_000, "{} vs {t}", s.stamp_ns);
                at[&s.stamp_ns]
            })
            .collect()
    };
    let roughness = |x: &[Vector3<f64>]| {
        let n = (x.len() - 2) as f64;
        let sq = x
            .windows(3)
            .map(|w| (w[2] - 2.0 * w[1] + w[0]).component_mul(&(w[2] - 2.0 * w[1] + w[0])))
            .sum::<Vector3<f64>>();
        (sq / n).map(f64::sqrt)
    };
    let slow = |x: &[Vector3<f64>]| -> Vec<Vector3<f64>> {
        x.windows(50)
            .step_by(10)
            .map(|w| w.iter().sum::<Vector3<f64>>() / 50.0)
            .collect()
    };
    let real_a: Vec<Vector3<f64>> = real.iter().map(|r| r.1).collect();
    let (raw, smooth) = (simulated(0.0), simulated(isfm_sim::TRAJECTORY_LOWPASS_HZ));
    let (r_real, r_raw, r_smooth) = (roughness(&real_a), roughness(&raw), roughness(&smooth));
    let slow_real = slow(&real_a);
    let slow_err = slow(&smooth)
        .iter()
        .zip(&slow_real)
        .map(|(a, b)| (a - b).norm_squared())
        .sum::<f64>()
        / slow_real.len() as f64;
    let spread = slow_real
        .iter()
        .map(|a| {
            (a - slow_real.iter().sum::<Vector3<f64>>() / slow_real.len() as f64).norm_squared()
        })
        .sum::<f64>()
        / slow_real.len() as f64;
    eprintln!(
        "accelerometer roughness (RMS second difference, m/s²): real {r_real:.2?}, \
         through the poses {r_raw:.2?}, low-passed {r_smooth:.2?}; 0.25 s means \
         {:.3} m/s² RMS apart (real spread {:.3})",
        slow_err.sqrt(),
        spread.sqrt()
    );
    for d in 0..3 {
        assert!(
            r_raw[d] > 1.5 * r_real[d],
            "axis {d}: {r_raw} against {r_real}"
        );
        assert!(
            r_smooth[d] < r_real[d],
            "axis {d}: {r_smooth} against {r_real}"
        );
    }
    assert!(slow_err.sqrt() < 0.2 * spread.sqrt());
}

/// The rotors' vibration: what it adds to the readings has the RMS asked
/// for, sums to a bounded amount over any span (no bias, no drift), is
/// high-passed (neighbouring samples anti-correlated), and leaves every
/// other draw of the seed as it was.
#[test]
fn vibration_is_high_frequency_and_changes_nothing_else() {
    let base = SimConfig::new(Scenario::Generic, 10.0, 21);
    let mut shaken = base.clone();
    shaken.vibration_accel_m_s2 = 1.0;
    shaken.vibration_gyro_rad_s = 0.03;
    let (a, b) = (simulate(&base).unwrap(), simulate(&shaken).unwrap());
    assert_eq!(a.groundtruth, b.groundtruth);
    assert_eq!(a.frames, b.frames);
    for (reading, rms) in [(0usize, 0.03), (1, 1.0)] {
        let d: Vec<Vector3<f64>> = a
            .imu
            .iter()
            .zip(&b.imu)
            .map(|(x, y)| {
                let (x, y) = if reading == 0 {
                    (x.gyro_rad_s, y.gyro_rad_s)
                } else {
                    (x.accel_m_s2, y.accel_m_s2)
                };
                Vector3::from(y) - Vector3::from(x)
            })
            .collect();
        let n = d.len() as f64;
        let got = (d.iter().map(|v| v.norm_squared()).sum::<f64>() / (3.0 * n)).sqrt();
        assert!((got / rms - 1.0).abs() < 0.05, "RMS {got} for {rms}");
        let mut sum = Vector3::zeros();
        let mut worst: f64 = 0.0;
        for v in &d {
            sum += v;
            worst = worst.max(sum.amax());
        }
        assert!(
            worst < 4.0 * rms,
            "a running sum of {worst} for an RMS of {rms}"
        );
        let lag1 = d.windows(2).map(|w| w[0].dot(&w[1])).sum::<f64>()
            / d.iter().map(|v| v.norm_squared()).sum::<f64>();
        assert!((lag1 + 0.5).abs() < 0.05, "lag-1 correlation {lag1}");
    }
}
