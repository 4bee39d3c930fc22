//! `isfm validator` with `--live`: the validator service and, on the
//! same session, the live view of the vehicle it watches, with its
//! running ATE and NEES beside the estimate.

use isfm_validator::cli::ValidatorArgs;

/// Arguments of `isfm validator`: the service's and `--live`.
#[derive(Debug, Clone, clap::Args)]
pub struct ValidatorCmd {
    /// The validator's own arguments.
    #[command(flatten)]
    pub args: ValidatorArgs,
    /// The live view (--live IP:PORT).
    #[command(flatten)]
    pub live: isfm_live::LiveArgs,
}

/// `isfm validator`.
pub fn run_cli(cmd: ValidatorCmd) -> anyhow::Result<()> {
    let Some(addr) = cmd.live.live else {
        return isfm_validator::cli::run_validator(cmd.args);
    };
    let config = cmd.args.config()?;
    isfm_bus::run_cli(
        &cmd.args.zenoh,
        "validator",
        |session, shutdown| async move {
            let vehicle = config.vehicle.clone();
            let server = isfm_live::start(addr, vehicle.as_str()).await?;
            // The reference calibration files list cameras in order, camera 0
            // first, as the validator reads them.
            let reference = isfm_live::Reference {
                body_from_camera: config
                    .running
                    .reference_body_from_camera
                    .iter()
                    .enumerate()
                    .map(|(n, c)| (u8::try_from(n).unwrap_or(u8::MAX), *c))
                    .collect(),
                time_offset_s: None,
            };
            let view = isfm_live::LiveView::new(server.handle(), vehicle.as_str(), reference);
            // The ground truth's world is not the estimator's here (the
            // validator aligns them itself): it is shown in its own frame.
            let (report, shown) = tokio::join!(
                isfm_validator::service::run(&session, config, shutdown.clone()),
                isfm_live::bus::show(&session, &vehicle, view, None, shutdown),
            );
            server.close(isfm_live::CLOSE_GRACE).await;
            shown?;
            anyhow::Ok(report?)
        },
    )
}
