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
        .route(
            "/app.js",
            get(|| async { asset("text/javascript", SCRIPT) }),
        )
        .route("/app.css", get(|| async { asset("text/css", STYLE) }))
        .route("/ws", get(ws))
        .route("/api/state", get(state))
        .route("/api/{op}", post(action))
        .layer(axum::extract::DefaultBodyLimit::max(MAX_BODY))
        .with_state(app);
    axum::serve(listener, router)
        .with_graceful_shutdown(async move {
            while !hub.stopping() {
                tokio::time::sleep(std::time::Duration::from_millis(100)).await;
            }
        })
        .await
}

fn asset(kind: &'static str, body: &'static str) -> Response {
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
    eprintln!("console: refused {what}: {why}");
    (code, axum::Json(json!({"error": why}))).into_response()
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
    let what = format!("action '{op}'");
    if let Err(e) = app.same_origin(&h) {
        return refused(StatusCode::FORBIDDEN, &what, &e);
    }
    let body: Value = match serde_json::from_slice(&body) {
        Ok(v) => v,
        Err(_) if body.is_empty() => Value::Null,
        Err(e) => return refused(StatusCode::BAD_REQUEST, &what, &format!("body: {e}")),
    };
    let job = match Job::parse(&op, &body) {
        Ok(j) => j,
        Err(e) => return refused(StatusCode::BAD_REQUEST, &what, &e),
    };
    if job.changes_rig()
        && let Err(e) = app.authorised(&h)
    {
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
    up.max_message_size(MAX_PAGE_MESSAGE)
        .max_frame_size(MAX_PAGE_MESSAGE)
        .on_upgrade(move |s| async move {
            let count = app.pages.clone();
            page(s, app).await;
            count.fetch_sub(1, AcqRel);
        })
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
