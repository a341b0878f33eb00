//! The designer's iceoryx2 ports: the joined sample/command stream it records from, the
//! excitation requests it sends the loop, the CLI's requests and its replies, the rig's status
//! board (the loop's version), the parameter client and its own status.

use super::record::Stream;
use crate::ipc::{DesignerReply, DesignerRequest, Endpoints, Excite, IpcError, Status};
use crate::runtime::ParamsClient;
use crate::runtime::shared::status::{StatusPublisher, StatusReader};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::ipc;

/// Every port of the designer.
pub struct Ports {
    /// Samples joined with commands.
    pub stream: Stream,
    excite: Publisher<ipc::Service, Excite, ()>,
    requests: Subscriber<ipc::Service, DesignerRequest, ()>,
    replies: Publisher<ipc::Service, DesignerReply, ()>,
    board: StatusReader,
    /// Publishes sets and waits for the loop's verdict.
    pub params: ParamsClient,
    /// The designer's own status.
    pub status: StatusPublisher,
}

impl Ports {
    /// Opens them on the process's node (`ep`) and on nodes of their own.
    pub fn new(ep: &Endpoints, status_hz: f64) -> Result<Self, IpcError> {
        let rig = ep.rig();
        Ok(Ports {
            stream: Stream::new(ep)?,
            excite: Endpoints::publisher(&ep.excite()?)?,
            requests: Endpoints::subscriber(&ep.designer_requests()?, 16)?,
            replies: Endpoints::publisher(&ep.designer_replies()?)?,
            board: StatusReader::new(rig, "modalrt-designer-board")?,
            params: ParamsClient::new(rig, "modalrt-designer-params")?,
            status: StatusPublisher::new(rig, "modalrt-designer-status", status_hz)?,
        })
    }

    /// Sends an excitation request (or renewal, or stop) to the loop.
    pub fn excite(&mut self, m: Excite) {
        if let Err(e) = self.excite.send_copy(m) {
            tracing::warn!("excitation request {}: {e:?}", m.id);
        }
        let _ = self.excite.update_connections();
    }

    /// The next request, if one arrived: its id and its body, or why the body cannot be
    /// read (too long, not UTF-8, another layout) — the id is always readable, so every
    /// request gets an answer.
    pub fn request(&mut self) -> Option<(u64, Result<String, String>)> {
        let r = self.requests.receive().ok()??;
        Some((
            r.id,
            r.text().map(str::to_string).map_err(|e| e.to_string()),
        ))
    }

    /// Sends a reply.
    pub fn reply(&mut self, request: u64, state: u32, progress: (u64, u64), json: &str) {
        match DesignerReply::new(request, state, json) {
            Ok(mut r) => {
                (r.done, r.total) = progress;
                let _ = self.replies.send_copy(r);
            }
            Err(e) => tracing::error!("reply to {request} not sent: {e}"),
        }
        let _ = self.replies.update_connections();
    }

    /// io's samples published and deadline misses so far, from its newest status.
    pub fn io_counts(&mut self) -> Option<(u64, u64)> {
        let _ = self.board.poll(|_| {});
        self.board
            .board
            .get(Status::IO)
            .map(|s| (s.cycles, s.misses))
    }

    /// The loop's newest status.
    pub fn loop_status(&mut self) -> Option<Status> {
        let _ = self.board.poll(|_| {});
        self.board.board.get(Status::LOOP).copied()
    }
}
