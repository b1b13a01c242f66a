//! The page's HTTP server (hyper 1, HTTP/1.1, loopback only): the page and its three.js
//! modules, the scene, the live feed as Server-Sent Events, a replay's runs, and a small
//! report hook the tests read the page's own state through.
//!
//! Paths:
//! - `/` and `/main.js`: the page (built into the binary from `viewer/web/`).
//! - `/three/build/*.js`, `/three/examples/jsm/**.js`: three.js from the project's
//!   `node_modules` (`make web`: `npm ci` of `viewer/package-lock.json`); nothing from a CDN.
//! - `/api/info`: `{"mode": "live" | "replay"}`.
//! - `/api/scene` (live): world, gates, home, trails. `/api/live` (live): one SSE event per
//!   feed tick (at most [`crate::FEED_RATE_HZ`]) with every vehicle's pose.
//! - `/api/replay` (replay): the runs.
//! - `POST /api/report`, `GET /api/report`: the page posts `window.__viewer` (at most
//!   [`MAX_REPORT_BYTES`]) when opened with `?report=1`; tests read it back.
//!
//! A slow page never blocks the ground station: the feed is a `watch` channel of the latest
//! snapshot, each page's connection has a queue of [`SSE_QUEUE`] events, and what does not fit
//! is dropped and counted (`feed_dropped`).

use std::convert::Infallible;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};

use bytes::Bytes;
use http_body::{Body, Frame};
use http_body_util::{BodyExt, Full, Limited};
use hyper::body::Incoming;
use hyper::server::conn::http1;
use hyper::service::service_fn;
use hyper::{Method, Request, Response, StatusCode};
use hyper_util::rt::TokioIo;
use tokio::net::TcpListener;
use tokio::sync::{mpsc, watch};

/// Largest report a page may post, bytes.
pub const MAX_REPORT_BYTES: usize = 64 * 1024;
/// Events queued per page connection before new ones are dropped.
pub const SSE_QUEUE: usize = 8;
/// Most page connections served at once (each is a task and a socket).
pub const MAX_CONNECTIONS: usize = 64;

pub const INDEX_HTML: &str = include_str!("../web/index.html");
pub const MAIN_JS: &str = include_str!("../web/main.js");

/// What the server serves besides the page.
pub enum Content {
    Live {
        /// Builds `/api/scene` on request (serialised outside any lock).
        scene: Arc<dyn Fn() -> Bytes + Send + Sync>,
        /// The latest feed event, `seq` first.
        feed: watch::Receiver<(u64, Bytes)>,
    },
    Replay {
        json: Bytes,
    },
}

pub struct Server {
    pub content: Content,
    /// `node_modules/three` of the project.
    pub three_dir: PathBuf,
    pub feed_dropped: Arc<AtomicU64>,
    pub report: Mutex<Option<Bytes>>,
    pub connections: AtomicU64,
}

type BoxBody = http_body_util::combinators::BoxBody<Bytes, Infallible>;

fn full(status: StatusCode, ctype: &str, body: impl Into<Bytes>) -> Response<BoxBody> {
    Response::builder()
        .status(status)
        .header("content-type", ctype)
        .header("cache-control", "no-store")
        .body(Full::new(body.into()).boxed())
        .unwrap_or_else(|_| Response::new(Full::new(Bytes::new()).boxed()))
}

fn text(status: StatusCode, msg: &str) -> Response<BoxBody> {
    full(status, "text/plain; charset=utf-8", msg.to_string())
}

/// The body of an SSE stream: events from a bounded queue.
struct SseBody {
    rx: mpsc::Receiver<Bytes>,
}

impl Body for SseBody {
    type Data = Bytes;
    type Error = Infallible;
    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, Infallible>>> {
        match self.rx.poll_recv(cx) {
            Poll::Ready(Some(b)) => Poll::Ready(Some(Ok(Frame::data(b)))),
            Poll::Ready(None) => Poll::Ready(None),
            Poll::Pending => Poll::Pending,
        }
    }
}

/// A path under `node_modules/three` that may be served: `build/*.js` or
/// `examples/jsm/**.js`, plain names only (no `..`, no hidden files).
pub fn three_path(rest: &str) -> Option<PathBuf> {
    let parts: Vec<&str> = rest.split('/').collect();
    let plain = |p: &&str| {
        !p.is_empty()
            && !p.starts_with('.')
            && p.chars()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
    };
    if !parts.iter().all(plain) || !rest.ends_with(".js") {
        return None;
    }
    let ok = (parts.len() == 2 && parts[0] == "build")
        || (parts.len() >= 3 && parts[0] == "examples" && parts[1] == "jsm");
    ok.then(|| parts.iter().collect())
}

impl Server {
    async fn handle(self: Arc<Self>, req: Request<Incoming>) -> Response<BoxBody> {
        let path = req.uri().path().to_string();
        match (req.method(), path.as_str()) {
            (&Method::GET, "/") | (&Method::GET, "/index.html") => {
                full(StatusCode::OK, "text/html; charset=utf-8", INDEX_HTML)
            }
            (&Method::GET, "/main.js") => {
                full(StatusCode::OK, "text/javascript; charset=utf-8", MAIN_JS)
            }
            (&Method::GET, "/api/info") => {
                let mode = match self.content {
                    Content::Live { .. } => "live",
                    Content::Replay { .. } => "replay",
                };
                full(
                    StatusCode::OK,
                    "application/json",
                    format!("{{\"mode\":\"{mode}\"}}"),
                )
            }
            (&Method::GET, "/api/scene") => match &self.content {
                Content::Live { scene, .. } => {
                    let scene = scene.clone();
                    let b = tokio::task::spawn_blocking(move || scene())
                        .await
                        .unwrap_or_default();
                    full(StatusCode::OK, "application/json", b)
                }
                Content::Replay { .. } => text(StatusCode::NOT_FOUND, "a replay has no live scene"),
            },
            (&Method::GET, "/api/replay") => match &self.content {
                Content::Replay { json } => full(StatusCode::OK, "application/json", json.clone()),
                Content::Live { .. } => text(StatusCode::NOT_FOUND, "the viewer is live"),
            },
            (&Method::GET, "/api/live") => match &self.content {
                Content::Live { feed, .. } => self.clone().sse(feed.clone()),
                Content::Replay { .. } => text(StatusCode::NOT_FOUND, "a replay has no live feed"),
            },
            (&Method::GET, "/api/report") => {
                match self.report.lock().ok().and_then(|r| r.clone()) {
                    Some(b) => full(StatusCode::OK, "application/json", b),
                    None => text(StatusCode::NOT_FOUND, "no report yet"),
                }
            }
            (&Method::POST, "/api/report") => {
                match Limited::new(req.into_body(), MAX_REPORT_BYTES)
                    .collect()
                    .await
                {
                    Ok(b) => {
                        let b = b.to_bytes();
                        if serde_json::from_slice::<serde_json::Value>(&b).is_err() {
                            return text(StatusCode::BAD_REQUEST, "a report is JSON");
                        }
                        if let Ok(mut r) = self.report.lock() {
                            *r = Some(b);
                        }
                        text(StatusCode::NO_CONTENT, "")
                    }
                    Err(_) => text(
                        StatusCode::PAYLOAD_TOO_LARGE,
                        &format!("a report has at most {MAX_REPORT_BYTES} bytes"),
                    ),
                }
            }
            (&Method::GET, p) if p.starts_with("/three/") => {
                let Some(rel) = three_path(&p["/three/".len()..]) else {
                    return text(StatusCode::NOT_FOUND, "not a three.js module");
                };
                let file = self.three_dir.join(rel);
                match tokio::task::spawn_blocking(move || std::fs::read(file)).await {
                    Ok(Ok(b)) => full(StatusCode::OK, "text/javascript; charset=utf-8", b),
                    _ => text(StatusCode::NOT_FOUND, "no such three.js module"),
                }
            }
            _ => text(StatusCode::NOT_FOUND, "not found"),
        }
    }

    fn sse(self: Arc<Self>, mut feed: watch::Receiver<(u64, Bytes)>) -> Response<BoxBody> {
        let (tx, rx) = mpsc::channel::<Bytes>(SSE_QUEUE);
        let dropped = self.feed_dropped.clone();
        tokio::spawn(async move {
            let mut last_seq: Option<u64> = None;
            // The page reconnects by itself (EventSource); tell it to wait 1 s.
            if tx
                .send(Bytes::from_static(b"retry: 1000\n\n"))
                .await
                .is_err()
            {
                return;
            }
            loop {
                let (seq, data) = feed.borrow_and_update().clone();
                if let Some(l) = last_seq
                    && seq > l + 1
                {
                    // Ticks this page missed while its queue was full or it was slow.
                    dropped.fetch_add(seq - l - 1, Ordering::Relaxed);
                }
                if last_seq != Some(seq) {
                    let mut ev = Vec::with_capacity(data.len() + 8);
                    ev.extend_from_slice(b"data: ");
                    ev.extend_from_slice(&data);
                    ev.extend_from_slice(b"\n\n");
                    match tx.try_send(Bytes::from(ev)) {
                        Ok(()) => {}
                        Err(mpsc::error::TrySendError::Full(_)) => {
                            dropped.fetch_add(1, Ordering::Relaxed);
                        }
                        Err(mpsc::error::TrySendError::Closed(_)) => return,
                    }
                    last_seq = Some(seq);
                }
                tokio::select! {
                    r = feed.changed() => if r.is_err() { return },
                    _ = tx.closed() => return,
                }
            }
        });
        Response::builder()
            .status(StatusCode::OK)
            .header("content-type", "text/event-stream")
            .header("cache-control", "no-store")
            .body(BodyExt::boxed(SseBody { rx }))
            .unwrap_or_else(|_| Response::new(Full::new(Bytes::new()).boxed()))
    }

    /// Serves connections on `listener` until the process ends.
    pub async fn serve(self: Arc<Self>, listener: TcpListener) {
        loop {
            let Ok((stream, peer)) = listener.accept().await else {
                continue;
            };
            if !peer.ip().is_loopback() {
                continue;
            }
            if self.connections.load(Ordering::Relaxed) >= MAX_CONNECTIONS as u64 {
                continue; // dropped: the socket closes
            }
            self.connections.fetch_add(1, Ordering::Relaxed);
            let me = self.clone();
            tokio::spawn(async move {
                let svc = {
                    let me = me.clone();
                    service_fn(move |req| {
                        let me = me.clone();
                        async move { Ok::<_, Infallible>(me.handle(req).await) }
                    })
                };
                let _ = http1::Builder::new()
                    .serve_connection(TokioIo::new(stream), svc)
                    .await;
                me.connections.fetch_sub(1, Ordering::Relaxed);
            });
        }
    }
}

/// The address the server listens on, refused unless loopback.
pub fn check_loopback(addr: &SocketAddr, flag: &str) -> anyhow::Result<()> {
    if !addr.ip().is_loopback() {
        anyhow::bail!("{flag} {addr}: only loopback addresses (127.0.0.0/8, ::1) are served");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_page_that_reads_nothing_loses_events_counted_and_never_holds_up_the_feed() {
        let (tx, rx) = watch::channel((0u64, Bytes::from_static(b"{}")));
        let server = Arc::new(Server {
            content: Content::Live {
                scene: Arc::new(Bytes::new),
                feed: rx.clone(),
            },
            three_dir: PathBuf::new(),
            feed_dropped: Arc::new(AtomicU64::new(0)),
            report: Mutex::new(None),
            connections: AtomicU64::new(0),
        });
        let body = server.clone().sse(rx);
        for seq in 1..=200u64 {
            // The feed's side never waits: a send is a store into the watch channel.
            tx.send((seq, Bytes::from_static(b"{\"vehicles\":[]}")))
                .unwrap();
            tokio::task::yield_now().await;
        }
        for _ in 0..10 {
            tokio::task::yield_now().await;
        }
        let dropped = server.feed_dropped.load(Ordering::Relaxed);
        // The queue holds SSE_QUEUE events (the first is the retry line); the rest is counted.
        assert!(
            ((200 - SSE_QUEUE as u64)..=200).contains(&dropped),
            "{dropped} dropped"
        );
        drop(body);
    }

    #[test]
    fn only_three_modules_are_served() {
        assert!(three_path("build/three.module.js").is_some());
        assert!(three_path("build/three.core.js").is_some());
        assert!(three_path("examples/jsm/controls/OrbitControls.js").is_some());
        for bad in [
            "../package.json",
            "build/../../x.js",
            "build/.hidden.js",
            "build/three.cjs",
            "src/Three.js",
            "examples/jsm/../../../etc/passwd",
            "build//three.module.js",
            "",
            "build/thr%2e.js",
        ] {
            assert!(three_path(bad).is_none(), "{bad}");
        }
    }
}
