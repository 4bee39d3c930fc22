//! The library behind the `isfm` command line: the offline tools and
//! `isfm demo` (with its plots). The binary only parses and dispatches.
#![deny(missing_docs)]

pub mod demo;
pub mod montecarlo;
pub mod plots;
pub mod run;
pub mod validator;
