//! The configuration a command runs the filter with: the defaults, then a
//! configuration file (`--config FILE`), then a Kalibr or EuRoC IMU file
//! (`--imu FILE`), then the command's own flags. Shared by `isfm
//! estimator`, `isfm run`, `isfm montecarlo` and `isfm demo`.

use anyhow::Context;
use isfm_dataset::ConfigFile;
use isfm_filter::startup::HandEyeOptions;
use isfm_filter::FilterConfig;
use std::path::{Path, PathBuf};

/// The flags that say where the filter's configuration comes from.
#[derive(Clone, Debug, Default, clap::Args)]
pub struct ConfigArgs {
    /// A configuration file (TOML; every key of `deploy/isfm.toml`, all
    /// optional): the filter's tuning ([filter.*]), the hand-eye start-up
    /// (`[startup]`) and the estimator service (`[estimator]`). The
    /// configuration a run used is written next to its outputs.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// The IMU's noise from a Kalibr `imu.yaml` or a EuRoC IMU
    /// `sensor.yaml`, instead of the dataset's or the file's.
    #[arg(long, value_name = "FILE")]
    pub imu: Option<PathBuf>,
}

/// The configuration, read.
#[derive(Clone, Debug, Default)]
pub struct Settings {
    /// The file, parsed (empty without one).
    pub file: ConfigFile,
    /// The filter's tuning.
    pub filter: FilterConfig,
    /// The hand-eye start-up.
    pub startup: HandEyeOptions,
    /// Whether the IMU's noise was given (by `--imu` or the file), so that
    /// a dataset's own `sensor.yaml` must not replace it.
    pub imu_given: bool,
}

impl ConfigArgs {
    /// Reads the files the flags name.
    pub fn settings(&self) -> anyhow::Result<Settings> {
        let file = ConfigFile::read_optional(self.config.as_deref())?;
        let mut filter: FilterConfig = file.section("filter")?;
        let startup: HandEyeOptions = file.section("startup")?;
        let mut imu_given = file.sets("filter.imu");
        if let Some(p) = &self.imu {
            filter.imu = isfm_dataset::calibration::read_imu(p)
                .with_context(|| format!("reading the IMU noise {}", p.display()))?;
            imu_given = true;
        }
        Ok(Settings {
            file,
            filter,
            startup,
            imu_given,
        })
    }
}

impl Settings {
    /// The configuration file's text of what a run used: the filter's
    /// tuning and the start-up, with `extra` sections.
    pub fn effective(
        &self,
        filter: &FilterConfig,
        extra: &[(&str, &dyn isfm_dataset::config::ErasedSection)],
    ) -> String {
        let mut sections: Vec<(&str, &dyn isfm_dataset::config::ErasedSection)> =
            vec![("filter", filter), ("startup", &self.startup)];
        sections.extend_from_slice(extra);
        isfm_dataset::config::effective(&sections)
    }

    /// Writes [`Settings::effective`] as `dir/config.toml`.
    pub fn write_effective(
        &self,
        dir: &Path,
        filter: &FilterConfig,
        extra: &[(&str, &dyn isfm_dataset::config::ErasedSection)],
    ) -> anyhow::Result<()> {
        let path = dir.join("config.toml");
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        std::fs::write(&path, self.effective(filter, extra))
            .with_context(|| format!("writing {}", path.display()))
    }
}
