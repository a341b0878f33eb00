//! The console's HTTP side: the page and its script (built in), one WebSocket per page for
//! everything the feed sends, and the actions. Every request is checked for where it comes
//! from: a `Host` that is not this console's address (DNS rebinding) or an `Origin` that is not
//! this page (another site's script) is refused, WebSockets included. An action that changes
//! the rig also needs the token printed at start (header `X-Modalrt-Token`), and none is taken
//! by a read-only console. Refusals are answered with their reason and written to stderr.

use super::Hub;
use super::actions::{Job, Jobs};
use axum::Router;
use axum::body::Bytes;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Path, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use serde_json::{Value, json};
use std::net::SocketAddr;
use std::sync::Arc;

const INDEX: &str = include_str!("assets/index.html");
const SCRIPT: &str = include_str!("assets/app.js");
const STYLE: &str = include_str!("assets/app.css");
/// Largest action body [bytes] (a parameter set's text is at most 16 KiB).
pub const MAX_BODY: usize = 64 * 1024;
/// Pages connected at once at most.
pub const MAX_PAGES: usize = 16;
/// Largest message a page may send [bytes] (pages send nothing the console reads).
const MAX_PAGE_MESSAGE: usize = 1024;

/// The server's state.
#[derive(Clone)]
pub struct App {
    hub: Arc<Hub>,
    token: Option<Arc<str>>,
    read_only: bool,
    addr: SocketAddr,
    jobs: Jobs,
    pages: Arc<std::sync::atomic::AtomicUsize>,
}

impl App {
    /// The console at `addr`; `token`: what actions need (none when read-only).
    pub fn new(
        hub: Arc<Hub>,
        token: Option<String>,
        read_only: bool,
        addr: SocketAddr,
        jobs: Jobs,
    ) -> App {
        App {
            hub,
            token: token.map(Into::into),
            read_only,
            addr,
            jobs,
            pages: Arc::default(),
        }
    }

    /// Whether the request's Host is this console and its Origin (if any) this page.
    fn same_origin(&self, h: &HeaderMap) -> Result<(), String> {
        let host = h
            .get(header::HOST)
            .and_then(|v| v.to_str().ok())
            .ok_or("no Host header")?;
        let port = self.addr.port();
        let ours = host == format!("localhost:{port}")
            || host.parse::<SocketAddr>().is_ok_and(|a| {
                a.port() == port && (a.ip() == self.addr.ip() || a.ip().is_loopback())
            });
        if !ours {
            return Err(format!("Host {host} is not this console"));
        }
        match h.get(header::ORIGIN).map(|v| v.to_str().unwrap_or("?")) {
            Some(o) if o != format!("http://{host}") => {
                Err(format!("cross-origin request from {o}"))
            }
            _ => Ok(()),
        }
    }

    fn authorised(&self, h: &HeaderMap) -> Result<(), String> {
        if self.read_only {
            return Err("the console is read-only".into());
        }
        let given = h
            .get("x-modalrt-token")
            .map(HeaderValue::as_bytes)
            .filter(|g| !g.is_empty());
        match (&self.token, given) {
            (Some(t), Some(g)) if equal(t.as_bytes(), g) => Ok(()),
            (_, None) => Err("no token (X-Modalrt-Token): the URL printed at start has it".into()),
            _ => Err("wrong token".into()),
        }
    }
}

/// Compares without stopping at the first difference.
fn equal(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |d, (x, y)| d | (x ^ y)) == 0
}

/// Serves until the hub stops.
pub async fn serve(listener: tokio::net::TcpListener, app: App) -> std::io::Result<()> {
    let hub = app.hub.clone();
    let router = Router::new()
        .route("/", get(index))
        .route("/app.js", get(script))
        .route("/app.css", get(style))
        .route("/ws", get(ws))
        .route("/api/state", get(state))
        .route("/api/{op}", post(action))
        .layer(axum::extract::DefaultBodyLimit::max(MAX_BODY))
        .with_state(app);
    axum::serve(Bounded::new(listener), router)
        .with_graceful_shutdown(async move {
            while !hub.stopping() {
                tokio::time::sleep(std::time::Duration::from_millis(100)).await;
            }
        })
        .await
}

/// Connections open at once at most (pages hold one each).
pub const MAX_CONNECTIONS: usize = 64;
/// A connection the console has written nothing to for this long is closed: a request that
/// never completes (half-open headers, a body that never comes), an idle keep-alive, a page
/// that stopped reading. Pages get a message every 100 ms.
pub const IDLE: std::time::Duration = std::time::Duration::from_secs(15);

/// The listener: at most [`MAX_CONNECTIONS`] (the rest wait in the kernel's backlog), each
/// closed after [`IDLE`] without a byte written to it.
struct Bounded {
    inner: tokio::net::TcpListener,
    slots: Arc<tokio::sync::Semaphore>,
}

impl Bounded {
    fn new(inner: tokio::net::TcpListener) -> Bounded {
        Bounded {
            inner,
            slots: Arc::new(tokio::sync::Semaphore::new(MAX_CONNECTIONS)),
        }
    }
}

impl axum::serve::Listener for Bounded {
    type Io = Guarded;
    type Addr = SocketAddr;

    async fn accept(&mut self) -> (Guarded, SocketAddr) {
        loop {
            let Ok(permit) = self.slots.clone().acquire_owned().await else {
                continue;
            };
            match self.inner.accept().await {
                Ok((io, addr)) => {
                    let idle = Box::pin(tokio::time::sleep(IDLE));
                    return (
                        Guarded {
                            io,
                            idle,
                            _permit: permit,
                        },
                        addr,
                    );
                }
                // out of descriptors or the like: wait instead of spinning
                Err(_) => tokio::time::sleep(std::time::Duration::from_millis(50)).await,
            }
        }
    }

    fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.inner.local_addr()
    }
}

/// A connection with its slot and its idle deadline (reset by every byte written).
struct Guarded {
    io: tokio::net::TcpStream,
    idle: std::pin::Pin<Box<tokio::time::Sleep>>,
    _permit: tokio::sync::OwnedSemaphorePermit,
}

impl tokio::io::AsyncRead for Guarded {
    fn poll_read(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &mut tokio::io::ReadBuf<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        if self.idle.as_mut().poll(cx).is_ready() {
            let e = std::io::Error::new(std::io::ErrorKind::TimedOut, "idle connection");
            return std::task::Poll::Ready(Err(e));
        }
        std::pin::Pin::new(&mut self.io).poll_read(cx, buf)
    }
}

impl tokio::io::AsyncWrite for Guarded {
    fn poll_write(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &[u8],
    ) -> std::task::Poll<std::io::Result<usize>> {
        let r = std::pin::Pin::new(&mut self.io).poll_write(cx, buf);
        if matches!(r, std::task::Poll::Ready(Ok(n)) if n > 0) {
            let at = tokio::time::Instant::now() + IDLE;
            self.idle.as_mut().reset(at);
        }
        r
    }

    fn poll_flush(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.io).poll_flush(cx)
    }

    fn poll_shutdown(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.io).poll_shutdown(cx)
    }
}

async fn script(State(app): State<App>, h: HeaderMap) -> Response {
    asset(&app, &h, "text/javascript", SCRIPT)
}

async fn style(State(app): State<App>, h: HeaderMap) -> Response {
    asset(&app, &h, "text/css", STYLE)
}

fn asset(app: &App, h: &HeaderMap, kind: &'static str, body: &'static str) -> Response {
    if let Err(e) = app.same_origin(h) {
        return refused(StatusCode::FORBIDDEN, "an asset", &e);
    }
    (
        [
            (header::CONTENT_TYPE, kind),
            (header::CACHE_CONTROL, "no-store"),
            (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
        ],
        body,
    )
        .into_response()
}

fn refused(code: StatusCode, what: &str, why: &str) -> Response {
    REFUSALS.note(&format!("console: refused {what}: {why}"));
    (code, axum::Json(json!({"error": why}))).into_response()
}

/// Refusals on stderr: at most [`RefusalLog::PER_SECOND`] lines a second, the rest counted
/// and said with the next line (a flood cannot fill a disk).
struct RefusalLog(std::sync::Mutex<(u64, u32, u64)>);

static REFUSALS: RefusalLog = RefusalLog(std::sync::Mutex::new((0, 0, 0)));

impl RefusalLog {
    const PER_SECOND: u32 = 10;

    fn note(&self, line: &str) {
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        let mut g = super::lock(&self.0);
        let (second, lines, dropped) = &mut *g;
        if *second != now {
            (*second, *lines) = (now, 0);
        }
        if *lines >= Self::PER_SECOND {
            *dropped += 1;
            return;
        }
        *lines += 1;
        // control characters escaped: a request cannot forge a line
        let clean: String = line
            .chars()
            .map(|c| {
                if c.is_control() {
                    c.escape_default().collect()
                } else {
                    c.to_string()
                }
            })
            .collect();
        match std::mem::take(dropped) {
            0 => eprintln!("{clean}"),
            n => eprintln!("{clean} ({n} more refusals not shown)"),
        }
    }
}

async fn index(State(app): State<App>, h: HeaderMap) -> Response {
    if let Err(e) = app.same_origin(&h) {
        return refused(StatusCode::FORBIDDEN, "the page", &e);
    }
    let csp = "default-src 'self'; style-src 'self' 'unsafe-inline'; connect-src 'self'; img-src 'self' data:; frame-ancestors 'none'";
    (
        [
            (header::CONTENT_TYPE, "text/html; charset=utf-8"),
            (header::CONTENT_SECURITY_POLICY, csp),
            (header::CACHE_CONTROL, "no-store"),
        ],
        INDEX,
    )
        .into_response()
}

async fn state(State(app): State<App>, h: HeaderMap) -> Response {
    if let Err(e) = app.same_origin(&h) {
        return refused(StatusCode::FORBIDDEN, "state", &e);
    }
    let kinds = [
        "spectra",
        "processes",
        "params",
        "log",
        "designer",
        "action",
    ];
    let m: serde_json::Map<String, Value> = kinds
        .iter()
        .map(|k| (k.to_string(), app.hub.latest(k).unwrap_or(Value::Null)))
        .collect();
    axum::Json(Value::Object(m)).into_response()
}

async fn action(
    State(app): State<App>,
    Path(op): Path<String>,
    h: HeaderMap,
    body: Bytes,
) -> Response {
    let what = format!("action {op:?}");
    if let Err(e) = app.same_origin(&h) {
        return refused(StatusCode::FORBIDDEN, &what, &e);
    }
    let body: Value = match serde_json::from_slice(&body) {
        Ok(v) => v,
        Err(_) if body.is_empty() => Value::Null,
        Err(e) => return refused(StatusCode::BAD_REQUEST, &what, &format!("body: {e}")),
    };
    let job = match Job::parse(&op, &body) {
        Ok(j) if j.changes_rig() => j,
        Ok(_) => {
            return refused(
                StatusCode::NOT_FOUND,
                &what,
                "not an action (the console asks the designer itself)",
            );
        }
        Err(e) => return refused(StatusCode::BAD_REQUEST, &what, &e),
    };
    if let Err(e) = app.authorised(&h) {
        app.hub.send(
            "refused",
            &json!({"type": "refused", "op": op, "error": e}),
            false,
        );
        return refused(StatusCode::FORBIDDEN, &what, &e);
    }
    match app.jobs.submit(job) {
        Ok(()) => (StatusCode::ACCEPTED, axum::Json(json!({"queued": op}))).into_response(),
        Err(e) => refused(StatusCode::CONFLICT, &what, &e),
    }
}

async fn ws(State(app): State<App>, h: HeaderMap, up: WebSocketUpgrade) -> Response {
    if let Err(e) = app.same_origin(&h) {
        return refused(StatusCode::FORBIDDEN, "a WebSocket", &e);
    }
    use std::sync::atomic::Ordering::AcqRel;
    if app.pages.fetch_add(1, AcqRel) >= MAX_PAGES {
        app.pages.fetch_sub(1, AcqRel);
        return refused(
            StatusCode::SERVICE_UNAVAILABLE,
            "a WebSocket",
            &format!("{MAX_PAGES} pages are open already"),
        );
    }
    // the slot is given back when the page ends — or when the handshake fails and the
    // callback is dropped unrun (a client that resets the connection after our 101)
    let slot = PageSlot(app.pages.clone());
    up.max_message_size(MAX_PAGE_MESSAGE)
        .max_frame_size(MAX_PAGE_MESSAGE)
        .on_upgrade(move |s| async move {
            let _slot = slot;
            page(s, app).await;
        })
}

/// One of the [`MAX_PAGES`] page slots, taken; given back on drop.
struct PageSlot(Arc<std::sync::atomic::AtomicUsize>);

impl Drop for PageSlot {
    fn drop(&mut self) {
        self.0.fetch_sub(1, std::sync::atomic::Ordering::AcqRel);
    }
}

/// One page: who it talks to, the backlog, then everything the feed sends (a page too slow
/// for it misses messages and is told how many; the strip chart shows those as gaps).
async fn page(mut s: WebSocket, app: App) {
    let mut rx = app.hub.subscribe();
    let hello = json!({"type": "hello", "rig": app.hub_rig(), "read_only": app.read_only,
        "decimate": super::lock(&app.hub.view).decimate(), "fs": super::view::FS});
    let mut first = vec![Arc::<str>::from(hello.to_string())];
    first.extend(app.hub.backlog());
    for m in first {
        if s.send(Message::Text(m.as_ref().into())).await.is_err() {
            return;
        }
    }
    loop {
        tokio::select! {
            m = rx.recv() => {
                let text: String = match m {
                    Ok(m) => m.as_ref().into(),
                    Err(tokio::sync::broadcast::error::RecvError::Lagged(n)) =>
                        json!({"type": "lagged", "messages": n}).to_string(),
                    Err(_) => return,
                };
                if s.send(Message::Text(text.into())).await.is_err() {
                    return;
                }
            }
            r = s.recv() => match r {
                Some(Ok(Message::Close(_))) | Some(Err(_)) | None => return,
                _ => {}
            },
            _ = tokio::time::sleep(std::time::Duration::from_millis(500)) => {
                if app.hub.stopping() { return; }
            }
        }
    }
}

impl App {
    fn hub_rig(&self) -> String {
        self.hub.rig.clone()
    }
}
