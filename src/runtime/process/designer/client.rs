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

/// A connection to a rig's designer.
pub struct DesignerClient {
    rig: String,
    _ep: Endpoints,
    requests: Publisher<ipc::Service, DesignerRequest, ()>,
    replies: Subscriber<ipc::Service, DesignerReply, ()>,
    /// Wait for the first reply this long.
    pub answer: Duration,
    /// Fail after this much silence once the designer has answered.
    pub silence: Duration,
}

impl DesignerClient {
    /// A client of rig `rig`'s designer.
    pub fn new(rig: &str) -> Result<Self, IpcError> {
        let node = format!("modalrt-designer-cli-{}", std::process::id());
        let ep = Endpoints::new(rig, &node)?;
        Ok(DesignerClient {
            rig: rig.to_string(),
            requests: Endpoints::publisher(&ep.designer_requests()?)?,
            replies: Endpoints::subscriber(&ep.designer_replies()?, 64)?,
            _ep: ep,
            answer: Duration::from_secs(5),
            silence: Duration::from_secs(20),
        })
    }

    /// Sends `request` (JSON) and waits for its result, calling `progress` on the way.
    pub fn call(
        &mut self,
        request: &serde_json::Value,
        mut progress: impl FnMut(&Progress),
    ) -> Result<serde_json::Value, ClientError> {
        if let Some(why) = designer_given_up(&self.rig) {
            return Err(ClientError::GivenUp {
                rig: self.rig.clone(),
                why,
            });
        }
        let id = fresh_id();
        let msg = DesignerRequest::new(id, &request.to_string())
            .map_err(|e| ClientError::Request(e.to_string()))?;
        self.requests
            .send_copy(msg)
            .map_err(|e| ClientError::Request(format!("sending: {e:?}")))?;
        let (start, mut heard) = (Instant::now(), None::<Instant>);
        loop {
            let _ = self.requests.update_connections();
            while let Ok(Some(r)) = self.replies.receive() {
                if r.request != id {
                    continue;
                }
                heard = Some(Instant::now());
                let body: serde_json::Value = r
                    .text()
                    .ok()
                    .and_then(|t| serde_json::from_str(t).ok())
                    .unwrap_or_default();
                match r.state {
                    DesignerReply::DONE => return Ok(body),
                    DesignerReply::FAILED => {
                        let why = body["error"].as_str().unwrap_or("failed").to_string();
                        return Err(ClientError::Failed(why));
                    }
                    _ => progress(&Progress {
                        done: r.done,
                        total: r.total,
                        body,
                    }),
                }
            }
            self.check_time(start, heard)?;
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    fn check_time(&self, start: Instant, heard: Option<Instant>) -> Result<(), ClientError> {
        match heard {
            None if start.elapsed() > self.answer => Err(match designer_given_up(&self.rig) {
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
