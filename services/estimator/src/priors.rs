//! The filter's camera priors from the dataset's reference calibration and
//! the user's `--calib-prior`: one place for the service, `isfm run`,
//! `isfm montecarlo` and `isfm demo`.

use anyhow::Context;
use isfm_dataset::{CalibPrior, CameraSensor};
use isfm_filter::CameraPrior;

/// One prior per camera of `sensors` (camera index, reference), starting
/// where `prior` says (`seed` draws a perturbation).
pub fn camera_priors(
    sensors: &[(u8, CameraSensor)],
    prior: &CalibPrior,
    seed: u64,
) -> anyhow::Result<Vec<CameraPrior>> {
    sensors
        .iter()
        .map(|(n, s)| {
            let m = prior
                .mount(*n, s, seed)
                .with_context(|| format!("camera {n}: the calibration prior {prior}"))?;
            Ok(CameraPrior::new(
                *n,
                s.intrinsics,
                m.body_from_camera,
                m.rotation_sigma_rad,
                m.translation_sigma_m,
            ))
        })
        .collect()
}
