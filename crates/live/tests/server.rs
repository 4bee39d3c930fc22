//! The server against a real WebSocket client on loopback: the handshake,
//! what a client is told first, subscriptions, a client's bad input, a
//! slow client and the close. Every wait has a timeout.

use futures_util::{SinkExt, StreamExt};
use isfm_live::protocol::{parse_message_data, Channel, SUBPROTOCOL};
use isfm_live::server::{client_request, LiveServer, CLIENT_QUEUE};
use std::time::Duration;
use tokio_tungstenite::tungstenite::Message;

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

const T: Duration = Duration::from_secs(10);

async fn within<F: std::future::Future>(what: &str, f: F) -> F::Output {
    tokio::time::timeout(T, f)
        .await
        .unwrap_or_else(|_| panic!("timed out waiting for {what}"))
}

fn channels() -> Vec<Channel> {
    (1..=2)
        .map(|id| Channel {
            id,
            topic: format!("/t{id}"),
            schema_name: "foxglove.PoseInFrame".to_owned(),
            schema: "{}".to_owned(),
        })
        .collect()
}

/// A server of [`channels`] on a free loopback port.
async fn server() -> LiveServer {
    LiveServer::bind("127.0.0.1:0".parse().unwrap(), channels())
        .await
        .unwrap()
}

async fn connect(server: &LiveServer) -> Ws {
    let req = client_request(server.local_addr()).unwrap();
    let (ws, resp) = within("the handshake", tokio_tungstenite::connect_async(req))
        .await
        .expect("handshake");
    assert_eq!(
        resp.headers().get("sec-websocket-protocol").unwrap(),
        SUBPROTOCOL
    );
    ws
}

async fn next(ws: &mut Ws) -> Message {
    within("a message", ws.next())
        .await
        .expect("stream open")
        .expect("a frame")
}

async fn next_json(ws: &mut Ws) -> serde_json::Value {
    match next(ws).await {
        Message::Text(t) => serde_json::from_str(t.as_str()).unwrap(),
        other => panic!("expected text, got {other:?}"),
    }
}

/// Connects and reads serverInfo and advertise.
async fn ready_client(server: &LiveServer) -> Ws {
    let mut ws = connect(server).await;
    assert_eq!(next_json(&mut ws).await["op"], "serverInfo");
    let adv = next_json(&mut ws).await;
    assert_eq!(adv["op"], "advertise");
    ws
}

async fn subscribe(ws: &mut Ws, server: &LiveServer, sub: u32, channel: u32) {
    ws.send(Message::text(format!(
        r#"{{"op":"subscribe","subscriptions":[{{"id":{sub},"channelId":{channel}}}]}}"#
    )))
    .await
    .unwrap();
    let h = server.handle();
    // The subscription is applied when the server has read it: wait for
    // that event, not for a while.
    within("the subscription", async {
        while !h.wants(channel) {
            tokio::task::yield_now().await;
        }
    })
    .await;
}

#[tokio::test]
async fn a_client_is_told_the_server_and_its_channels_first() {
    let server = server().await;
    let mut ws = connect(&server).await;
    let info = next_json(&mut ws).await;
    assert_eq!(info["op"], "serverInfo");
    assert_eq!(info["name"], "isfm");
    let adv = next_json(&mut ws).await;
    assert_eq!(adv["op"], "advertise");
    let topics: Vec<&str> = adv["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["topic"].as_str().unwrap())
        .collect();
    assert_eq!(topics, ["/t1", "/t2"]);
}

#[tokio::test]
async fn a_subscriber_gets_its_channel_s_messages_under_its_id_and_no_others() {
    let server = server().await;
    let mut ws = ready_client(&server).await;
    let h = server.handle();
    assert!(!h.wants(1));
    h.publish(1, 5, b"before");
    subscribe(&mut ws, &server, 42, 1).await;
    h.publish(2, 6, b"other channel");
    h.publish(1, 7, b"{\"a\":1}");
    let Message::Binary(b) = next(&mut ws).await else {
        panic!("expected a binary frame")
    };
    assert_eq!(parse_message_data(&b), Some((42, 7, &b"{\"a\":1}"[..])));
    ws.send(Message::text(
        r#"{"op":"unsubscribe","subscriptionIds":[42]}"#,
    ))
    .await
    .unwrap();
    within("the unsubscription", async {
        while h.wants(1) {
            tokio::task::yield_now().await;
        }
    })
    .await;
    assert_eq!(h.sent(), 1);
}

#[tokio::test]
async fn malformed_client_json_is_answered_and_survived() {
    let server = server().await;
    let mut ws = ready_client(&server).await;
    ws.send(Message::text("{not json")).await.unwrap();
    let st = next_json(&mut ws).await;
    assert_eq!(st["op"], "status");
    assert_eq!(st["level"], 2);
    ws.send(Message::text(
        r#"{"op":"subscribe","subscriptions":[{"id":1,"channelId":99}]}"#,
    ))
    .await
    .unwrap();
    let st = next_json(&mut ws).await;
    assert_eq!(st["level"], 1, "an unknown channel is a warning: {st}");
    // Still served.
    subscribe(&mut ws, &server, 3, 2).await;
    server.handle().publish(2, 1, b"{}");
    assert!(matches!(next(&mut ws).await, Message::Binary(_)));
}

#[tokio::test]
async fn a_client_without_the_subprotocol_is_refused() {
    let server = server().await;
    let r = within(
        "the refusal",
        tokio_tungstenite::connect_async(format!("ws://{}", server.local_addr())),
    )
    .await;
    assert!(r.is_err(), "a plain WebSocket client was accepted");
}

#[tokio::test]
async fn a_client_that_does_not_read_loses_messages_counted_and_the_producer_never_waits() {
    let server = server().await;
    let mut ws = ready_client(&server).await;
    subscribe(&mut ws, &server, 1, 1).await;
    let h = server.handle();
    // Large frames fill the socket buffers and then the queue: the
    // client reads nothing meanwhile.
    let payload = vec![b'x'; 64 * 1024];
    let n = CLIENT_QUEUE * 4;
    let started = std::time::Instant::now();
    for i in 0..n {
        h.publish(1, i as i64, &payload);
    }
    let took = started.elapsed();
    assert!(h.dropped() > 0, "nothing dropped of {n} frames");
    assert_eq!(h.dropped() + h.sent(), n as u64);
    assert!(took < Duration::from_secs(5), "publishing took {took:?}");
    // The client is still connected and gets frames when it reads.
    assert!(matches!(next(&mut ws).await, Message::Binary(_)));
    assert_eq!(h.clients(), 1);
}

#[tokio::test]
async fn closing_delivers_what_was_queued_then_a_close_frame() {
    let server = server().await;
    let mut ws = ready_client(&server).await;
    subscribe(&mut ws, &server, 9, 1).await;
    let h = server.handle();
    for i in 0..100 {
        h.publish(1, i, b"{}");
    }
    let closing = tokio::spawn(server.close(T));
    let mut stamps = Vec::new();
    loop {
        match within("the close", ws.next()).await {
            Some(Ok(Message::Binary(b))) => {
                stamps.push(parse_message_data(&b).expect("message data").1);
            }
            Some(Ok(Message::Close(_))) | None => break,
            Some(Ok(_)) => {}
            Some(Err(e)) => panic!("{e}"),
        }
    }
    assert_eq!(stamps, (0..100).collect::<Vec<u64>>());
    within("close to return", closing).await.unwrap();
}
