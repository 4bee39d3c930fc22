//! # isfm-dataset: the files a user brings and gets
//!
//! - [`euroc`]: datasets in the EuRoC ASL layout (`mav0/imu0/data.csv`,
//!   `mav0/cam{n}/data.csv` with `data/*.png` or a pre-tracked
//!   `features.csv`, `sensor.yaml`, ground truth). The simulator writes this
//!   layout, so one reader serves real and simulated data.
//! - [`yaml`]: EuRoC `sensor.yaml` files and Kalibr camchains.
//! - [`calibration`]: calibration files of every tool (EuRoC, Kalibr,
//!   OpenVINS, isfm's own), in and out.
//! - [`config`]: the configuration file (`--config FILE`, TOML).
//! - [`prior`]: where the camera-IMU calibration starts (`--calib-prior`).
//! - [`tum`]: TUM trajectories (`t tx ty tz qx qy qz qw`, seconds).
//! - [`gray`]: images (PNG, JPEG, BMP bytes, raw colour) to 8-bit grey.
//! - [`ros2`]: ROS 2 bags (MCAP, CDR `sensor_msgs/Imu`, `Image`,
//!   `CompressedImage`).
//!
//! Readers never stop at the first bad row: a malformed, non-finite or
//! out-of-order row is skipped and recorded in [`Loaded::rejected`] with its
//! line and cause, so that the caller can report it and go on. A missing
//! file or an unusable calibration is an [`Error`] naming the path.
#![deny(missing_docs)]

pub mod calibration;
pub mod config;
pub mod euroc;
pub mod gray;
pub mod prior;
pub mod ros2;
pub mod tum;
pub mod yaml;

mod error;
mod rows;

pub use config::ConfigFile;
pub use error::{Error, Result};
pub use euroc::Dataset;
pub use prior::{CalibPrior, MountPrior};
pub use rows::{Loaded, Rejected};
pub use yaml::{CameraSensor, ImuNoise};
