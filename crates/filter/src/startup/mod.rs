//! What comes before the filter: a camera rotation prior too wide for the
//! filter's linearisation is first refined by hand-eye calibration
//! ([`handeye`]), gyro against the visual rotations of the first seconds.

pub mod handeye;
