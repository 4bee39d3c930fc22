//! Integration tests: each starts the real `isfm` binary as separate
//! processes and talks to them over Zenoh on loopback (explicit
//! `tcp/127.0.0.1:PORT` endpoints, multicast scouting off). Every wait has a
//! timeout; nothing sleeps to synchronise: the tests wait for the
//! services' health messages and for matching subscribers instead.
//!
//! The binary is `target/<profile>/isfm` next to this test binary (cargo
//! builds it for `cargo test --workspace`, through `app`'s own
//! tests), or `$ISFM_BIN`.

mod util;

mod estimator;
mod logger;
mod partition;
mod pipeline;
mod realdata;
mod replay;
mod restart;
mod router;
