//! The demo's figures, in the spirit of the paper's: the trajectory seen
//! from above against ground truth and against inertial only; the
//! innovations over time; the calibration and gravity errors converging
//! inside their 3σ bounds.
//!
//! Text needs a TrueType font: `ISFM_FONT`, or DejaVu Sans where Debian's
//! `fonts-dejavu-core` puts it. Without one the plots are skipped with a
//! warning (everything else the demo writes does not depend on them).

use anyhow::Context;
use isfm_dataset::tum::StampedPose;
use isfm_estimator::service::Diagnostic;
use isfm_proto::state::cov_index;
use isfm_proto::StateEstimate;
use nalgebra::{Isometry3, Vector3};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// What the plots are drawn from.
pub struct DemoData<'a> {
    /// Every state received.
    pub states: &'a [StateEstimate],
    /// Ground truth, the simulator's world (z up).
    pub groundtruth_world: &'a [Isometry3<f64>],
    /// The ground-truth pose at the estimator's start: maps the
    /// estimator's world into the simulator's.
    pub gt_from_est: Isometry3<f64>,
    /// The estimate, the estimator's world.
    pub trajectory: &'a [StampedPose],
    /// The inertial-only estimate, the estimator's world.
    pub inertial: &'a [StampedPose],
    /// Innovations reported by the estimator.
    pub diagnostics: &'a [Diagnostic],
    /// The true mounting of each camera (`body_from_camera`).
    pub truth_body_from_camera: &'a [Isometry3<f64>],
    /// True gravity in the estimator's world.
    pub gravity_truth_est: Vector3<f64>,
    /// Time origin of the plots, ns.
    pub t0_ns: i64,
}

const FONT: &str = "sans-serif";
const BLUE_: RGBColor = RGBColor(31, 119, 180);
const ORANGE_: RGBColor = RGBColor(255, 127, 14);
const GREEN_: RGBColor = RGBColor(44, 160, 44);
const RED_: RGBColor = RGBColor(214, 39, 40);
const GREY_: RGBColor = RGBColor(120, 120, 120);

/// Registers a TrueType font for plotters once; `false` if none is found.
fn font_ready() -> bool {
    static READY: OnceLock<bool> = OnceLock::new();
    *READY.get_or_init(|| {
        let mut candidates: Vec<PathBuf> = Vec::new();
        if let Some(p) = std::env::var_os("ISFM_FONT") {
            candidates.push(PathBuf::from(p));
        }
        candidates.extend(
            [
                "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
                "/usr/share/fonts/TTF/DejaVuSans.ttf",
                "/usr/share/fonts/dejavu/DejaVuSans.ttf",
                "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
            ]
            .map(PathBuf::from),
        );
        for path in candidates {
            let Ok(bytes) = std::fs::read(&path) else {
                continue;
            };
            // plotters keeps the font for the life of the process.
            let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            if plotters::style::register_font(FONT, FontStyle::Normal, bytes).is_ok() {
                return true;
            }
        }
        false
    })
}

/// One line of a panel.
struct Series<'a> {
    name: &'a str,
    color: RGBColor,
    width: u32,
    points: Vec<(f64, f64)>,
}

fn series(name: &str, color: RGBColor, width: u32, points: Vec<(f64, f64)>) -> Series<'_> {
    Series {
        name,
        color,
        width,
        points,
    }
}

/// A range holding every finite value, padded by 5 %.
fn padded(values: impl Iterator<Item = f64>) -> Range<f64> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return 0.0..1.0;
    }
    let pad = ((hi - lo) * 0.05).max(1e-9);
    (lo - pad)..(hi + pad)
}

/// Draws one panel with a legend; `square` keeps x and y at one scale
/// (a map). `limits` overrides the automatic ranges.
fn panel(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    lines: &[Series<'_>],
    square: bool,
    limits: Option<(Range<f64>, Range<f64>)>,
) -> anyhow::Result<()> {
    let (mut xr, mut yr) = limits.unwrap_or_else(|| {
        (
            padded(lines.iter().flat_map(|s| s.points.iter().map(|p| p.0))),
            padded(lines.iter().flat_map(|s| s.points.iter().map(|p| p.1))),
        )
    });
    if square {
        let (w, h) = area.dim_in_pixel();
        let (cx, cy) = ((xr.start + xr.end) / 2.0, (yr.start + yr.end) / 2.0);
        let per_px = ((xr.end - xr.start) / f64::from(w.max(1)))
            .max((yr.end - yr.start) / f64::from(h.max(1)));
        xr = (cx - per_px * f64::from(w) / 2.0)..(cx + per_px * f64::from(w) / 2.0);
        yr = (cy - per_px * f64::from(h) / 2.0)..(cy + per_px * f64::from(h) / 2.0);
    }
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT, 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .build_cartesian_2d(xr.clone(), yr.clone())?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .label_style((FONT, 12))
        .light_line_style(RGBColor(235, 235, 235).mix(1.0))
        .draw()?;
    for s in lines {
        // Lines leaving the range (a drifting inertial-only run) are clipped
        // to it, point by point, so they do not smear across the frame.
        let inside: Vec<(f64, f64)> = s
            .points
            .iter()
            .copied()
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .map(|(x, y)| (x.clamp(xr.start, xr.end), y.clamp(yr.start, yr.end)))
            .collect();
        let style = s.color.stroke_width(s.width);
        chart
            .draw_series(LineSeries::new(inside, style))?
            .label(s.name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], style));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(GREY_)
        .label_font((FONT, 12))
        .draw()?;
    Ok(())
}

fn seconds(stamp_ns: i64, t0_ns: i64) -> f64 {
    (stamp_ns - t0_ns) as f64 * 1e-9
}

fn sigma(s: &StateEstimate, i: usize) -> f64 {
    s.covariance
        .get(i, i)
        .map_or(f64::NAN, |v| v.max(0.0).sqrt())
}

/// Writes every plot into `dir`; returns the files written (none, with a
/// warning, when no font is available).
pub fn demo_plots(dir: &Path, d: &DemoData<'_>) -> anyhow::Result<Vec<PathBuf>> {
    if !font_ready() {
        tracing::warn!(
            "no TrueType font found (install fonts-dejavu-core or set ISFM_FONT): plots skipped"
        );
        return Ok(Vec::new());
    }
    let files = [
        (dir.join("trajectory_topview.png"), 0),
        (dir.join("innovation.png"), 1),
        (dir.join("calibration_convergence.png"), 2),
    ];
    for (path, which) in &files {
        let drawn = match which {
            0 => trajectory_plot(path, d),
            1 => innovation_plot(path, d),
            _ => calibration_plot(path, d),
        };
        drawn.with_context(|| format!("drawing {}", path.display()))?;
    }
    Ok(files.into_iter().map(|(p, _)| p).collect())
}

/// Bird's-eye view (x, y of the simulator's z-up world): ground truth, the
/// estimate and the inertial-only estimate, both mapped into that world by
/// the true start pose (no alignment: what is seen is the drift).
fn trajectory_plot(path: &Path, d: &DemoData<'_>) -> anyhow::Result<()> {
    let root = BitMapBackend::new(path, (1600, 800)).into_drawing_area();
    root.fill(&WHITE)?;
    let (left, right) = root.split_horizontally(800);
    let xy = |poses: &mut dyn Iterator<Item = Isometry3<f64>>| -> Vec<(f64, f64)> {
        poses
            .map(|p| (p.translation.vector.x, p.translation.vector.y))
            .collect()
    };
    let gt = xy(&mut d.groundtruth_world.iter().copied());
    let est = xy(&mut d
        .trajectory
        .iter()
        .map(|p| d.gt_from_est * p.world_from_body));
    let io = xy(&mut d.inertial.iter().map(|p| d.gt_from_est * p.world_from_body));
    panel(
        &left,
        "Top view: estimate vs ground truth",
        "x [m]",
        "y [m]",
        &[
            series("ground truth", GREY_, 3, gt.clone()),
            series("vision-inertial (isfm)", BLUE_, 2, est.clone()),
        ],
        true,
        None,
    )?;
    // The inertial-only run drifts far: the right panel holds it whole,
    // bounded to 50× the ground truth's extent so a divergence stays legible.
    let span = |v: &[(f64, f64)]| padded(v.iter().flat_map(|p| [p.0, p.1]));
    let g = span(&gt);
    let reach = (g.end - g.start).max(1.0) * 50.0;
    let clamp = |r: Range<f64>, c: f64| r.start.max(c - reach)..r.end.min(c + reach);
    let (cx, cy) = (
        gt.iter().map(|p| p.0).sum::<f64>() / gt.len().max(1) as f64,
        gt.iter().map(|p| p.1).sum::<f64>() / gt.len().max(1) as f64,
    );
    let all: Vec<(f64, f64)> = gt.iter().chain(&est).chain(&io).copied().collect();
    let xr = clamp(padded(all.iter().map(|p| p.0)), cx);
    let yr = clamp(padded(all.iter().map(|p| p.1)), cy);
    panel(
        &right,
        "Top view: against inertial only (same IMU, no camera)",
        "x [m]",
        "y [m]",
        &[
            series("ground truth", GREY_, 3, gt),
            series("vision-inertial (isfm)", BLUE_, 2, est),
            series("inertial only", RED_, 2, io),
        ],
        true,
        Some((xr, yr)),
    )?;
    root.present()?;
    Ok(())
}

/// IMU innovation (gyro and accelerometer, norm) and the camera update's
/// RMS innovation over time.
fn innovation_plot(path: &Path, d: &DemoData<'_>) -> anyhow::Result<()> {
    let root = BitMapBackend::new(path, (1400, 1050)).into_drawing_area();
    root.fill(&WHITE)?;
    let rows = root.split_evenly((3, 1));
    let (mut gyro, mut accel, mut cam) = (Vec::new(), Vec::new(), Vec::new());
    for e in d.diagnostics {
        match e {
            Diagnostic::Imu {
                stamp_ns,
                innovation: v,
            } => {
                let t = seconds(*stamp_ns, d.t0_ns);
                gyro.push((t, Vector3::new(v[0], v[1], v[2]).norm()));
                accel.push((t, Vector3::new(v[3], v[4], v[5]).norm()));
            }
            Diagnostic::Camera {
                stamp_ns,
                rms_innovation_px,
                inliers,
                ..
            } if *inliers > 0 => {
                cam.push((seconds(*stamp_ns, d.t0_ns), *rms_innovation_px));
            }
            Diagnostic::Camera { .. } => {}
        }
    }
    panel(
        &rows[0],
        "IMU innovation: gyroscope",
        "t [s]",
        "|gyro innovation| [rad/s]",
        &[series("|ν_gyro|", BLUE_, 1, gyro)],
        false,
        None,
    )?;
    panel(
        &rows[1],
        "IMU innovation: accelerometer",
        "t [s]",
        "|accel innovation| [m/s²]",
        &[series("|ν_accel|", ORANGE_, 1, accel)],
        false,
        None,
    )?;
    panel(
        &rows[2],
        "Camera innovation (inliers, before the update)",
        "t [s]",
        "RMS innovation [px]",
        &[series("RMS reprojection innovation", GREEN_, 1, cam)],
        false,
        None,
    )?;
    root.present()?;
    Ok(())
}

/// Camera 0's rotation and translation error and the gravity error, per
/// axis, with the filter's ±3σ.
fn calibration_plot(path: &Path, d: &DemoData<'_>) -> anyhow::Result<()> {
    let root = BitMapBackend::new(path, (1800, 1200)).into_drawing_area();
    root.fill(&WHITE)?;
    let cells = root.split_evenly((3, 3));
    let truth = d.truth_body_from_camera.first().copied();
    // At most ~2000 points a line: enough for the eye, quick to draw.
    let step = (d.states.len() / 2000).max(1);
    let states: Vec<&StateEstimate> = d.states.iter().step_by(step).collect();
    let axis = ["x", "y", "z"];
    // (row title, unit, scale, error per state, σ index)
    type ErrFn<'a> = Box<dyn Fn(&StateEstimate) -> Option<Vector3<f64>> + 'a>;
    let rot_err: ErrFn = Box::new(|s| {
        let e = s.cameras.first()?.body_from_camera.to_nalgebra()?;
        let t = truth?;
        // Right perturbation in the camera frame, as the covariance holds
        // it: R_true = R_est · Exp(δθ).
        Some((e.rotation.inverse() * t.rotation).scaled_axis())
    });
    let trans_err: ErrFn = Box::new(|s| {
        let e = s.cameras.first()?.body_from_camera.to_nalgebra()?;
        Some(truth?.translation.vector - e.translation.vector)
    });
    let grav_err: ErrFn =
        Box::new(|s| Some(d.gravity_truth_est - Vector3::from(s.gravity_world_m_s2)));
    let rows: [(&str, &str, f64, ErrFn, usize); 3] = [
        (
            "cam0 rotation error",
            "deg",
            180.0 / std::f64::consts::PI,
            rot_err,
            cov_index::CAMERAS,
        ),
        (
            "cam0 translation error",
            "cm",
            100.0,
            trans_err,
            cov_index::CAMERAS + 3,
        ),
        ("gravity error", "m/s²", 1.0, grav_err, cov_index::GRAVITY),
    ];
    for (r, (title, unit, scale, err, base)) in rows.iter().enumerate() {
        for (k, ax) in axis.iter().enumerate() {
            let (mut e, mut hi, mut lo) = (Vec::new(), Vec::new(), Vec::new());
            for s in states.iter().copied() {
                let t = seconds(s.stamp_ns, d.t0_ns);
                if let Some(v) = err(s) {
                    e.push((t, v[k] * scale));
                }
                let s3 = 3.0 * sigma(s, *base + k) * scale;
                hi.push((t, s3));
                lo.push((t, -s3));
            }
            // The first σ are the prior's, which can dwarf the error later
            // on: the y range follows the error, with room for the bounds
            // once they have shrunk to it.
            let err_span = e.iter().map(|p| p.1.abs()).fold(0.0, f64::max);
            let late_sigma = hi
                .iter()
                .skip(hi.len() / 10)
                .map(|p| p.1)
                .fold(0.0, f64::max);
            let lim = err_span.max(late_sigma).max(1e-9) * 1.15;
            let xr = padded(e.iter().chain(&hi).map(|p| p.0));
            panel(
                &cells[r * 3 + k],
                &format!("{title}, {ax}"),
                "t [s]",
                unit,
                &[
                    series("error", BLUE_, 2, e),
                    series("+3σ", RED_, 1, hi),
                    series("−3σ", RED_, 1, lo),
                ],
                false,
                Some((xr, -lim..lim)),
            )?;
        }
    }
    root.present()?;
    Ok(())
}
