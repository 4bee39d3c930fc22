//! Helpers for tests that open real sessions on loopback.

use std::net::TcpListener;

/// A `tcp/127.0.0.1:PORT` endpoint on a port that was free a moment ago.
///
/// The OS picks the port; the listener is closed before Zenoh binds it, so
/// another process could take it in between. On a test machine that race is
/// rare, and a bind failure is a clear error rather than a hang.
pub fn free_endpoint() -> std::io::Result<String> {
    let listener = TcpListener::bind("127.0.0.1:0")?;
    Ok(format!("tcp/127.0.0.1:{}", listener.local_addr()?.port()))
}
