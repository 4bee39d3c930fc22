//! The WebSocket server: accepts Foxglove clients, advertises a fixed set
//! of channels, keeps each client's subscriptions and sends it the
//! messages of the channels it subscribed to.
//!
//! The producer (the filter's loop, or a bus callback) must never wait for
//! a client: [`LiveHandle::publish`] only puts the frame into each
//! subscribed client's bounded queue and returns. A client whose queue is
//! full (a slow link, a paused browser tab) loses that message; it is
//! counted ([`LiveHandle::dropped`]) and logged once per client, and the
//! client stays connected, so it sees the newest state once it catches up.
//! A client that subscribed to nothing costs nothing, and
//! [`LiveHandle::wants`] lets a producer skip encoding a channel no one
//! watches.

use crate::protocol::{self, Channel, ClientMessage, Level};
use futures_util::{SinkExt, StreamExt};
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::mpsc;
use tokio_tungstenite::tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tokio_tungstenite::tungstenite::http::{HeaderValue, StatusCode};
use tokio_tungstenite::tungstenite::Message;

/// Messages a client may have queued before the newest are dropped for it:
/// a few seconds of the pose at IMU rate, so a brief stall of the link
/// loses nothing, and a client that stays behind loses, not the producer.
pub const CLIENT_QUEUE: usize = 1024;

/// Why the server could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// The address could not be bound.
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        /// The address asked for.
        addr: SocketAddr,
        /// Why.
        source: std::io::Error,
    },
}

/// One connected client, as the producer sees it.
struct Client {
    /// Where it connected from, for the log.
    peer: SocketAddr,
    /// Channel id → the client's subscription id.
    subscriptions: HashMap<u32, u32>,
    /// Its queue of outgoing frames.
    tx: mpsc::Sender<Message>,
    /// Whether its queue overflowed already (logged once).
    dropping: bool,
}

/// State shared between the producer, the accept loop and the clients.
struct Shared {
    channels: Vec<Channel>,
    /// Per client id.
    clients: Mutex<HashMap<u64, Client>>,
    /// Frames dropped for a full client queue, over all clients.
    dropped: AtomicU64,
    /// Frames queued to clients.
    sent: AtomicU64,
    /// Set by [`LiveServer::close`]: no new clients.
    closing: AtomicBool,
}

impl Shared {
    fn clients(&self) -> std::sync::MutexGuard<'_, HashMap<u64, Client>> {
        // A panic while holding the lock leaves maps that are still
        // consistent (every update is a single insert or remove).
        self.clients.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// The producer's side: cheap to clone, usable from any thread, never
/// blocks on a client.
#[derive(Clone)]
pub struct LiveHandle {
    shared: Arc<Shared>,
}

impl LiveHandle {
    /// Whether any client subscribes to `channel`.
    pub fn wants(&self, channel: u32) -> bool {
        self.shared
            .clients()
            .values()
            .any(|c| c.subscriptions.contains_key(&channel))
    }

    /// Sends `payload` (one JSON message) on `channel`, stamped
    /// `stamp_ns`, to every client subscribed to it; a client whose queue
    /// is full loses it (counted).
    pub fn publish(&self, channel: u32, stamp_ns: i64, payload: &[u8]) {
        let stamp = u64::try_from(stamp_ns).unwrap_or(0);
        let mut clients = self.shared.clients();
        for c in clients.values_mut() {
            let Some(&sub) = c.subscriptions.get(&channel) else {
                continue;
            };
            let frame = Message::binary(protocol::message_data(sub, stamp, payload));
            match c.tx.try_send(frame) {
                Ok(()) => {
                    self.shared.sent.fetch_add(1, Ordering::Relaxed);
                }
                Err(mpsc::error::TrySendError::Full(_)) => {
                    self.shared.dropped.fetch_add(1, Ordering::Relaxed);
                    if !c.dropping {
                        c.dropping = true;
                        tracing::warn!(
                            client = %c.peer,
                            "live view: a client is not keeping up; its messages are dropped \
                             (counted) until it does"
                        );
                    }
                }
                // Its writer ended; the reader removes it.
                Err(mpsc::error::TrySendError::Closed(_)) => {}
            }
        }
    }

    /// Frames dropped for clients that did not keep up.
    pub fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }

    /// Frames queued to clients.
    pub fn sent(&self) -> u64 {
        self.shared.sent.load(Ordering::Relaxed)
    }

    /// Clients connected now.
    pub fn clients(&self) -> usize {
        self.shared.clients().len()
    }
}

/// A running server. Dropping it stops accepting but leaves connected
/// clients to end on their own; [`LiveServer::close`] ends them cleanly.
pub struct LiveServer {
    handle: LiveHandle,
    addr: SocketAddr,
    accept: tokio::task::JoinHandle<()>,
    /// The clients' writer tasks, which [`LiveServer::close`] waits for.
    writers: Arc<Mutex<Vec<tokio::task::JoinHandle<()>>>>,
}

impl LiveServer {
    /// Listens on `addr` (port 0 picks a free one: see
    /// [`LiveServer::local_addr`]) and serves `channels` on the current
    /// tokio runtime.
    pub async fn bind(addr: SocketAddr, channels: Vec<Channel>) -> Result<LiveServer, ServerError> {
        let listener = tokio::net::TcpListener::bind(addr)
            .await
            .map_err(|source| ServerError::Bind { addr, source })?;
        let local = listener
            .local_addr()
            .map_err(|source| ServerError::Bind { addr, source })?;
        let shared = Arc::new(Shared {
            channels,
            clients: Mutex::new(HashMap::new()),
            dropped: AtomicU64::new(0),
            sent: AtomicU64::new(0),
            closing: AtomicBool::new(false),
        });
        let writers = Arc::new(Mutex::new(Vec::new()));
        // The session id tells a reconnecting Foxglove whether it is the
        // same server (keep its panels' data) or a new run.
        let session_id = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_millis())
            .to_string();
        let accept = tokio::spawn(accept_loop(
            listener,
            Arc::clone(&shared),
            Arc::clone(&writers),
            session_id,
        ));
        Ok(LiveServer {
            handle: LiveHandle { shared },
            addr: local,
            accept,
            writers,
        })
    }

    /// The address it listens on.
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// The producer's handle.
    pub fn handle(&self) -> LiveHandle {
        self.handle.clone()
    }

    /// Stops accepting, lets every client receive what is queued for it
    /// and a close frame, waiting at most `grace` for them, then drops
    /// the rest; says how many messages slow clients lost.
    pub async fn close(self, grace: Duration) {
        self.handle.shared.closing.store(true, Ordering::Relaxed);
        self.accept.abort();
        // Dropping the senders ends each writer after its queue.
        self.handle.shared.clients().clear();
        let writers: Vec<_> =
            std::mem::take(&mut *self.writers.lock().unwrap_or_else(|p| p.into_inner()));
        let all = futures_util::future::join_all(writers);
        if tokio::time::timeout(grace, all).await.is_err() {
            tracing::warn!(
                ?grace,
                "live view: clients still receiving at the end were cut off"
            );
        }
        let dropped = self.handle.dropped();
        if dropped > 0 {
            tracing::warn!(
                dropped,
                sent = self.handle.sent(),
                "live view: messages dropped for clients that did not keep up"
            );
        }
        tracing::info!(sent = self.handle.sent(), dropped, "live view closed");
    }
}

async fn accept_loop(
    listener: tokio::net::TcpListener,
    shared: Arc<Shared>,
    writers: Arc<Mutex<Vec<tokio::task::JoinHandle<()>>>>,
    session_id: String,
) {
    let mut next_id: u64 = 0;
    loop {
        let (stream, peer) = match listener.accept().await {
            Ok(s) => s,
            Err(e) => {
                // Out of file descriptors and the like: the next accept
                // may work; do not spin.
                tracing::warn!(error = %e, "live view: accept failed");
                tokio::time::sleep(Duration::from_millis(100)).await;
                continue;
            }
        };
        if shared.closing.load(Ordering::Relaxed) {
            return;
        }
        next_id += 1;
        let id = next_id;
        let shared = Arc::clone(&shared);
        let writers = Arc::clone(&writers);
        let info = protocol::server_info("isfm", &session_id);
        tokio::spawn(async move {
            if let Err(e) = serve(stream, peer, id, shared, writers, info).await {
                tracing::info!(client = %peer, error = %e, "live view: client ended");
            }
        });
    }
}

/// The handshake's check: a client must ask for the Foxglove subprotocol,
/// and the response names it (Foxglove refuses a server that does not).
#[allow(clippy::result_large_err)] // tungstenite's callback type
fn choose_subprotocol(req: &Request, mut resp: Response) -> Result<Response, ErrorResponse> {
    let asked = req
        .headers()
        .get_all("sec-websocket-protocol")
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .any(|p| p.trim() == protocol::SUBPROTOCOL);
    if !asked {
        let mut err = ErrorResponse::new(Some(format!(
            "this server speaks only the {} subprotocol",
            protocol::SUBPROTOCOL
        )));
        *err.status_mut() = StatusCode::BAD_REQUEST;
        return Err(err);
    }
    resp.headers_mut().insert(
        "sec-websocket-protocol",
        HeaderValue::from_static(protocol::SUBPROTOCOL),
    );
    Ok(resp)
}

async fn serve(
    stream: tokio::net::TcpStream,
    peer: SocketAddr,
    id: u64,
    shared: Arc<Shared>,
    writers: Arc<Mutex<Vec<tokio::task::JoinHandle<()>>>>,
    info: String,
) -> Result<(), tokio_tungstenite::tungstenite::Error> {
    // Small frames at IMU rate: Nagle's delay would batch them by 40 ms.
    let _ = stream.set_nodelay(true);
    let ws = tokio_tungstenite::accept_hdr_async(stream, choose_subprotocol).await?;
    let (mut sink, mut source) = ws.split();
    // serverInfo and advertise go first, straight to the socket, so that
    // no data frame can overtake them.
    sink.send(Message::text(info)).await?;
    sink.send(Message::text(protocol::advertise(&shared.channels)))
        .await?;
    let (tx, mut rx) = mpsc::channel::<Message>(CLIENT_QUEUE);
    // The reader answers through a weak sender, so that the producer's
    // dropping the client (at close) ends the writer.
    let replies = tx.downgrade();
    {
        let mut clients = shared.clients();
        if shared.closing.load(Ordering::Relaxed) {
            return Ok(());
        }
        clients.insert(
            id,
            Client {
                peer,
                subscriptions: HashMap::new(),
                tx,
                dropping: false,
            },
        );
    }
    tracing::info!(client = %peer, "live view: client connected");
    let writer = tokio::spawn(async move {
        while let Some(m) = rx.recv().await {
            if sink.send(m).await.is_err() {
                return;
            }
        }
        let _ = sink.send(Message::Close(None)).await;
        let _ = sink.flush().await;
    });
    writers
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .push(writer);
    let reply = |level: Level, text: String| {
        if let Some(tx) = replies.upgrade() {
            let _ = tx.try_send(Message::text(protocol::status(level, &text)));
        }
    };
    while let Some(msg) = source.next().await {
        let text = match msg {
            Ok(Message::Text(t)) => t,
            Ok(Message::Close(_)) | Err(_) => break,
            // Pings are answered by tungstenite; this server takes no
            // binary client messages (no clientPublish capability).
            Ok(_) => continue,
        };
        match ClientMessage::parse(text.as_str()) {
            Ok(ClientMessage::Subscribe(subs)) => {
                let mut unknown = Vec::new();
                {
                    let mut clients = shared.clients();
                    let Some(c) = clients.get_mut(&id) else { break };
                    for s in subs {
                        if shared.channels.iter().any(|ch| ch.id == s.channel_id) {
                            c.subscriptions.insert(s.channel_id, s.id);
                        } else {
                            unknown.push(s.channel_id);
                        }
                    }
                }
                if !unknown.is_empty() {
                    reply(Level::Warning, format!("no such channels: {unknown:?}"));
                }
            }
            Ok(ClientMessage::Unsubscribe(ids)) => {
                let mut clients = shared.clients();
                let Some(c) = clients.get_mut(&id) else { break };
                c.subscriptions.retain(|_, sub| !ids.contains(sub));
            }
            Ok(ClientMessage::Other(op)) => {
                tracing::debug!(client = %peer, op, "live view: operation not supported, ignored");
            }
            Err(e) => {
                tracing::warn!(client = %peer, error = %e, "live view: unreadable client message");
                reply(Level::Error, e.to_string());
            }
        }
    }
    shared.clients().remove(&id);
    tracing::info!(client = %peer, "live view: client disconnected");
    Ok(())
}

/// The HTTP request with which a Foxglove client opens `ws://{addr}`:
/// the WebSocket upgrade asking for [`protocol::SUBPROTOCOL`] (for tests
/// and tools that watch a live view without Foxglove).
pub fn client_request(addr: SocketAddr) -> Result<Request, tokio_tungstenite::tungstenite::Error> {
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    let mut req = format!("ws://{addr}").into_client_request()?;
    req.headers_mut().insert(
        "sec-websocket-protocol",
        HeaderValue::from_static(protocol::SUBPROTOCOL),
    );
    Ok(req)
}
