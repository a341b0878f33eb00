//! The CLI's side of the designer protocol: send a request, follow its progress, get the
//! result. Never hangs: without a first reply within `answer` or with silence longer than
//! `silence` afterwards (a designer killed and not back), it fails with the reason. A designer
//! restarted by the supervisor serves the request again and the client carries on.

use crate::ipc::{DesignerReply, DesignerRequest, Endpoints, IpcError};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::ipc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Why a request did not succeed.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// An endpoint could not be set up.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// The request does not fit a message.
    #[error("{0}")]
    Request(String),
    /// No designer answered.
    #[error(
        "no designer on rig '{rig}' answered within {secs} s (does the rig file have [designer]? is `modalrt up` running?)"
    )]
    NoAnswer {
        /// Rig.
        rig: String,
        /// The wait [s].
        secs: f64,
    },
    /// The designer went silent.
    #[error(
        "the designer on rig '{rig}' went silent for {secs} s while working (killed and not restarted?)"
    )]
    Silent {
        /// Rig.
        rig: String,
        /// The silence [s].
        secs: f64,
    },
    /// The designer refused or failed.
    #[error("{0}")]
    Failed(String),
    /// `modalrt up` gave up on the designer (its restart limit); the rig runs without it.
    #[error("the designer of rig '{rig}' is not running: {why} (io, loop and logger run on)")]
    GivenUp {
        /// Rig.
        rig: String,
        /// The supervisor's account.
        why: String,
    },
}

/// The supervisor's account if it gave up on rig `rig`'s designer (a short look at status).
pub fn designer_given_up(rig: &str) -> Option<String> {
    use crate::ipc::Status;
    let node = format!("modalrt-designer-cli-board-{}", std::process::id());
    let mut r = crate::runtime::shared::status::StatusReader::new(rig, &node).ok()?;
    let end = Instant::now() + Duration::from_millis(300);
    while Instant::now() < end {
        let _ = r.poll(|_| {});
        if let Some(st) = r.board.get(Status::SUPERVISOR) {
            let gone = st.flags & Status::GAVE_UP != 0 && st.message().contains("modalrt-designer");
            return gone.then(|| st.message().to_string());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

/// Progress as the designer reports it.
#[derive(Debug, Clone)]
pub struct Progress {
    /// Work done.
    pub done: u64,
    /// Work in all.
    pub total: u64,
    /// `{"phase": …, "detail": …}`.
    pub body: serde_json::Value,
}

/// How requests reach a designer and its replies come back: shared memory on the rig's host
/// ([`LocalLink`]) or the rig's bridge ([`crate::runtime::bridge::remote::RemoteDesigner`]).
pub trait DesignerLink {
    /// Sends a request.
    fn send(&mut self, r: &DesignerRequest) -> Result<(), ClientError>;
    /// The replies that came since the last call (keeping connections up).
    fn poll(&mut self, each: &mut dyn FnMut(&DesignerReply));
    /// The supervisor's account if it gave up on the designer.
    fn given_up(&mut self) -> Option<String>;
}

/// The designer on this host, over iceoryx2.
pub struct LocalLink {
    rig: String,
    _ep: Endpoints,
    requests: Publisher<ipc::Service, DesignerRequest, ()>,
    replies: Subscriber<ipc::Service, DesignerReply, ()>,
}

impl LocalLink {
    /// The link to rig `rig`'s designer.
    pub fn new(rig: &str) -> Result<Self, IpcError> {
        let node = format!("modalrt-designer-cli-{}", std::process::id());
        let ep = Endpoints::new(rig, &node)?;
        Ok(LocalLink {
            rig: rig.to_string(),
            requests: Endpoints::publisher(&ep.designer_requests()?)?,
            replies: Endpoints::subscriber(&ep.designer_replies()?, 64)?,
            _ep: ep,
        })
    }
}

impl DesignerLink for LocalLink {
    fn send(&mut self, r: &DesignerRequest) -> Result<(), ClientError> {
        self.requests
            .send_copy(*r)
            .map(|_| ())
            .map_err(|e| ClientError::Request(format!("sending: {e:?}")))
    }

    fn poll(&mut self, each: &mut dyn FnMut(&DesignerReply)) {
        let _ = self.requests.update_connections();
        while let Ok(Some(r)) = self.replies.receive() {
            each(&r);
        }
    }

    fn given_up(&mut self) -> Option<String> {
        designer_given_up(&self.rig)
    }
}

/// A connection to a rig's designer.
pub struct DesignerClient {
    rig: String,
    link: Box<dyn DesignerLink>,
    /// Wait for the first reply this long.
    pub answer: Duration,
    /// Fail after this much silence once the designer has answered.
    pub silence: Duration,
}

impl DesignerClient {
    /// A client of rig `rig`'s designer on this host.
    pub fn new(rig: &str) -> Result<Self, IpcError> {
        Ok(Self::over(rig, Box::new(LocalLink::new(rig)?)))
    }

    /// A client of rig `rig`'s designer over `link`.
    pub fn over(rig: &str, link: Box<dyn DesignerLink>) -> Self {
        DesignerClient {
            rig: rig.to_string(),
            link,
            answer: Duration::from_secs(5),
            silence: Duration::from_secs(20),
        }
    }

    /// Sends `request` (JSON) and waits for its result, calling `progress` on the way.
    pub fn call(
        &mut self,
        request: &serde_json::Value,
        mut progress: impl FnMut(&Progress),
    ) -> Result<serde_json::Value, ClientError> {
        if let Some(why) = self.link.given_up() {
            return Err(ClientError::GivenUp {
                rig: self.rig.clone(),
                why,
            });
        }
        let id = fresh_id();
        let msg = DesignerRequest::new(id, &request.to_string())
            .map_err(|e| ClientError::Request(e.to_string()))?;
        self.link.send(&msg)?;
        let (start, mut heard) = (Instant::now(), None::<Instant>);
        loop {
            let mut end = None;
            self.link.poll(&mut |r: &DesignerReply| {
                if r.request != id || end.is_some() {
                    return;
                }
                heard = Some(Instant::now());
                let body: serde_json::Value = r
                    .text()
                    .ok()
                    .and_then(|t| serde_json::from_str(t).ok())
                    .unwrap_or_default();
                match r.state {
                    DesignerReply::DONE => end = Some(Ok(body)),
                    DesignerReply::FAILED => {
                        let why = body["error"].as_str().unwrap_or("failed").to_string();
                        end = Some(Err(ClientError::Failed(why)));
                    }
                    _ => progress(&Progress {
                        done: r.done,
                        total: r.total,
                        body,
                    }),
                }
            });
            if let Some(e) = end {
                return e;
            }
            self.check_time(start, heard)?;
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    fn check_time(&mut self, start: Instant, heard: Option<Instant>) -> Result<(), ClientError> {
        match heard {
            None if start.elapsed() > self.answer => Err(match self.link.given_up() {
                Some(why) => ClientError::GivenUp {
                    rig: self.rig.clone(),
                    why,
                },
                None => ClientError::NoAnswer {
                    rig: self.rig.clone(),
                    secs: self.answer.as_secs_f64(),
                },
            }),
            Some(t) if t.elapsed() > self.silence => Err(ClientError::Silent {
                rig: self.rig.clone(),
                secs: self.silence.as_secs_f64(),
            }),
            _ => Ok(()),
        }
    }
}

/// A request id above every earlier one: the wall clock in ns.
fn fresh_id() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(1, |d| d.as_nanos() as u64)
}
