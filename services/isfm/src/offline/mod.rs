//! The offline tools: `isfm run` on a dataset, `isfm montecarlo` over
//! seeded simulations. The same filter as the estimator service, driven
//! from memory.

pub mod montecarlo;
pub mod outputs;
pub mod run;
