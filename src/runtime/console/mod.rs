//! The lab console (`modalrt console`): a web page served by modalrt itself — strip charts,
//! live spectra, the processes, parameter sets, the designer and the log — reading the rig
//! like any other subscriber (zero-copy on this host, or through its bridge), so io and the
//! loop never wait for it or for its pages.
//!
//! Three threads: the feed ([`feed`]: the rig's records into the [`view::View`], messages to
//! every page), the actions worker ([`actions`]: one designer request or parameter publish at a
//! time, as the CLI makes them) and the HTTP/WebSocket server ([`server`], tokio). The page
//! (`assets/`) is built into the binary: nothing is loaded from anywhere else.

pub mod actions;
pub mod feed;
pub mod server;
pub mod view;

use crate::runtime::bridge::auth::Credentials;
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

/// How to reach a rig behind its bridge.
#[derive(Clone)]
pub struct Remote {
    /// The bridge's Zenoh endpoint.
    pub endpoint: String,
    /// Zenoh user and password (a bridge with `read_auth`).
    pub login: Option<(String, String)>,
    /// Credentials to sign writes with, and which user.
    pub signing: Option<(Credentials, Option<String>)>,
}

impl Remote {
    /// A session to rig `rig`'s bridge.
    pub fn connect(&self, rig: &str) -> Result<crate::runtime::bridge::remote::RemoteRig, String> {
        let login = self.login.as_ref().map(|(u, p)| (u.as_str(), p.as_str()));
        crate::runtime::bridge::remote::RemoteRig::connect(&self.endpoint, rig, login)
            .map_err(|e| e.to_string())
    }
}

/// What `modalrt console` runs.
#[derive(Clone)]
pub struct ConsoleArgs {
    /// The rig.
    pub rig: String,
    /// Address to listen on.
    pub listen: SocketAddr,
    /// Through the rig's bridge instead of shared memory.
    pub remote: Option<Remote>,
    /// No actions at all: no buttons, every action refused.
    pub read_only: bool,
    /// What the page shows and how.
    pub view: view::ViewConfig,
}

/// Why the console could not run.
#[derive(Debug, thiserror::Error)]
pub enum ConsoleError {
    /// The listening socket.
    #[error("cannot listen on {addr}: {source}")]
    Listen {
        /// The address.
        addr: SocketAddr,
        /// Why.
        source: std::io::Error,
    },
    /// The rig's records could not be subscribed to.
    #[error("rig '{rig}': {message}")]
    Feed {
        /// The rig.
        rig: String,
        /// Why.
        message: String,
    },
    /// A setting.
    #[error("{0}")]
    Config(String),
}

/// What the threads share: the view, the newest message of each kind (for a page that
/// connects) and the channel every page listens to.
pub struct Hub {
    /// The view the feed fills.
    pub view: Mutex<view::View>,
    latest: Mutex<BTreeMap<&'static str, Arc<str>>>,
    tx: tokio::sync::broadcast::Sender<Arc<str>>,
    /// Set at shutdown.
    pub stop: Arc<AtomicBool>,
    /// The rig's name.
    pub rig: String,
}

impl Hub {
    fn new(rig: &str, v: view::View, stop: Arc<AtomicBool>) -> Hub {
        Hub {
            rig: rig.to_string(),
            view: Mutex::new(v),
            latest: Mutex::default(),
            tx: tokio::sync::broadcast::channel(256).0,
            stop,
        }
    }

    /// Sends `msg` to every page; `keep`: also the newest of its kind for pages to come.
    pub fn send(&self, kind: &'static str, msg: &serde_json::Value, keep: bool) {
        let m: Arc<str> = msg.to_string().into();
        if keep {
            lock(&self.latest).insert(kind, m.clone());
        }
        let _ = self.tx.send(m);
    }

    /// What a page that connects now is sent first: the kept messages, then the whole strip
    /// window.
    pub fn backlog(&self) -> Vec<Arc<str>> {
        let mut v: Vec<Arc<str>> = lock(&self.latest).values().cloned().collect();
        v.push(lock(&self.view).strip(true).to_string().into());
        v
    }

    /// The kept message of `kind`, parsed.
    pub fn latest(&self, kind: &str) -> Option<serde_json::Value> {
        let m = lock(&self.latest).get(kind).cloned()?;
        serde_json::from_str(&m).ok()
    }

    /// A listener for what comes from now on.
    pub fn subscribe(&self) -> tokio::sync::broadcast::Receiver<Arc<str>> {
        self.tx.subscribe()
    }

    /// Whether the console is stopping.
    pub fn stopping(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }
}

/// A lock whatever a panicked holder left (the state stays usable: it is counters and windows).
pub fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// A fresh token for the actions (128 bits from the OS, hex).
pub fn fresh_token() -> String {
    let b: [u8; 16] = rand::random();
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// Runs the console until `stop`; `on_ready` gets the URL to open (with the token unless
/// read-only) once it listens.
pub fn run(
    args: ConsoleArgs,
    stop: Arc<AtomicBool>,
    on_ready: impl FnOnce(&str),
) -> Result<(), ConsoleError> {
    let hub = Arc::new(Hub::new(
        &args.rig,
        view::View::new(args.view).map_err(ConsoleError::Config)?,
        stop.clone(),
    ));
    let token = (!args.read_only).then(fresh_token);
    let jobs = actions::start(&args, hub.clone());
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .map_err(|e| ConsoleError::Config(format!("tokio: {e}")))?;
    let listener = rt
        .block_on(tokio::net::TcpListener::bind(args.listen))
        .map_err(|source| ConsoleError::Listen {
            addr: args.listen,
            source,
        })?;
    let addr = listener.local_addr().unwrap_or(args.listen);
    let url = match &token {
        Some(t) => format!("http://{addr}/?token={t}"),
        None => format!("http://{addr}/"),
    };
    let feeder = feed::spawn(&args, hub.clone()).map_err(|message| ConsoleError::Feed {
        rig: args.rig.clone(),
        message,
    })?;
    on_ready(&url);
    let app = server::App::new(hub.clone(), token, args.read_only, addr, jobs);
    let served = rt.block_on(server::serve(listener, app));
    stop.store(true, Ordering::Relaxed);
    let _ = feeder.join();
    served.map_err(|e| ConsoleError::Config(format!("server: {e}")))
}
