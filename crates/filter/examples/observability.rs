//! Prints the §3 rank table of `docs/experiments.md` (issue 25 item 2):
//! the observability of the filter's linearised model for each motion
//! class, against the paper's claims.
//!
//! `cargo run -p isfm-filter --example observability` (`-- --verbose`
//! adds every singular value, the weakest observed direction and what
//! the unnamed directions move; `-- --no-norm` leaves the
//! pseudo-measurement of `‖γ‖` out).

use isfm_filter::observability::{cuts, markdown, table, Sensors};
use isfm_filter::FilterConfig;
use isfm_proto::camera::CameraIntrinsics;
use isfm_sim::{euroc_cam0_body_from_camera, motion::attitude_looking_along_x};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let verbose = std::env::args().any(|a| a == "--verbose");
    let mount = euroc_cam0_body_from_camera();
    let rest = attitude_looking_along_x(&mount.rotation);
    let focal = CameraIntrinsics::euroc_cam0().fx;
    let mut sensors = Sensors::from_config(&FilterConfig::default(), 100.0, 10.0, focal);
    if std::env::args().any(|a| a == "--no-norm") {
        sensors.gravity_norm_sigma = None;
    }
    let rows = table(mount, rest, sensors)?;
    println!("{}", markdown(&rows));
    println!("{}", cuts(&rows));
    if verbose {
        for row in &rows {
            let r = &row.report;
            println!("{}: closest point {:.2} m", row.class.name(), r.min_depth_m);
            println!("  weakest observed: {}", r.weakest.join(", "));
            println!("  in the null space: {}", r.in_null.join("; "));
            let sv: Vec<String> = r
                .singular_values
                .iter()
                .map(|x| format!("{x:.2e}"))
                .collect();
            println!("  σ: {}", sv.join(" "));
            for u in &r.unexplained_states {
                println!("  unnamed, moving most: {}", u.join(", "));
            }
        }
    }
    Ok(())
}
