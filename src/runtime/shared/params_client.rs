//! Publish a parameter set to a running loop and wait for its verdict — the CLI's `params
//! publish` and the designer's way of switching a controller on.
//!
//! The set goes out on `…/params` (publish-subscribe with history 1); the client keeps calling
//! `update_connections()` so a loop that subscribes late still receives it, and reads the loop's
//! status until it reports the version as accepted (active, or scheduled with
//! `activate_at`) or rejected (with the reason). The client must live until then.

use crate::control::params::ParamSet;
use crate::ipc::payload::ParamsMsgError;
use crate::ipc::{Endpoints, IpcError, ParamsMsg, Status};
use crate::rt::now_ns;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::ipc;
use std::time::Duration;

/// Why a set was not taken.
#[derive(Debug, thiserror::Error)]
pub enum PublishError {
    /// The set does not fit the wire format.
    #[error(transparent)]
    Capacity(#[from] ParamsMsgError),
    /// An endpoint could not be set up.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// Sending failed.
    #[error("publishing: {0}")]
    Send(String),
    /// The loop refused it.
    #[error("loop rejected version {version}: {reason}")]
    Rejected {
        /// The set's version.
        version: u64,
        /// The loop's reason.
        reason: String,
    },
    /// No verdict in time.
    #[error("no verdict from a loop on modalrt/{rig} within {secs} s (is it running?)")]
    Timeout {
        /// Rig name.
        rig: String,
        /// The wait [s].
        secs: f64,
    },
}

/// The loop's acceptance.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Accepted {
    /// The set's version.
    pub version: u64,
    /// The loop's message (e.g. "activates at sample …").
    pub message: String,
}

/// A parameter publisher with a view of the loop's status.
pub struct ParamsClient {
    rig: String,
    _ep: Endpoints,
    publisher: Publisher<ipc::Service, ParamsMsg, ()>,
    status: Subscriber<ipc::Service, Status, ()>,
}

impl ParamsClient {
    /// A client for rig `rig`, as iceoryx2 node `node_name`.
    pub fn new(rig: &str, node_name: &str) -> Result<Self, IpcError> {
        let ep = Endpoints::new(rig, node_name)?;
        let publisher = Endpoints::publisher(&ep.params()?)?;
        let status = Endpoints::subscriber(&ep.status()?, 64)?;
        Ok(ParamsClient {
            rig: rig.to_string(),
            _ep: ep,
            publisher,
            status,
        })
    }

    /// Sends `set` (used from the cycle answering sample `activate_at`, or at once when 0) and
    /// waits up to `timeout` for the loop's verdict.
    pub fn publish(
        &mut self,
        set: &ParamSet,
        activate_at: u64,
        timeout: Duration,
    ) -> Result<Accepted, PublishError> {
        let mut msg = ParamsMsg::from_params(set, activate_at)?;
        msg.t_pub_ns = now_ns();
        self.publisher
            .send_copy(msg)
            .map_err(|e| PublishError::Send(format!("{e:?}")))?;
        let end = msg.t_pub_ns + timeout.as_nanos() as u64;
        while now_ns() < end {
            let _ = self.publisher.update_connections();
            while let Ok(Some(s)) = self.status.receive() {
                if let Some(answer) = answer(&s, msg.t_pub_ns, set.version, activate_at > 0) {
                    return answer;
                }
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        Err(PublishError::Timeout {
            rig: self.rig.clone(),
            secs: timeout.as_secs_f64(),
        })
    }
}

/// The loop's answer about `version` in status `s`, if `s` is the loop's, from `since_ns` on
/// (the rig's clock) and says one: accepted (with its message) or rejected (the reason).
pub fn answer(
    s: &Status,
    since_ns: u64,
    version: u64,
    scheduled: bool,
) -> Option<Result<Accepted, PublishError>> {
    if s.source != Status::LOOP || s.t_ns < since_ns {
        return None;
    }
    Some(match verdict(s, version, scheduled)? {
        Ok(()) => Ok(Accepted {
            version,
            message: s.message(),
        }),
        Err(reason) => Err(PublishError::Rejected { version, reason }),
    })
}

/// What one loop status says about `version`: accepted, rejected (the reason), or nothing yet.
/// The loop clears `rejected_version` when it accepts a set.
pub fn verdict(s: &Status, version: u64, scheduled: bool) -> Option<Result<(), String>> {
    if s.rejected_version == version {
        return Some(Err(s.message()));
    }
    let seen = s.last_seen_version >= version;
    (seen && (s.active_version == version || scheduled)).then_some(Ok(()))
}

/// The next free parameter-set version of rig `rig`: one above the highest its loop has seen
/// (active, or published and rejected) — what `--version next` takes.
pub fn next_version(rig: &str) -> Result<u64, String> {
    let node = format!("modalrt-next-version-{}", std::process::id());
    let board = crate::runtime::shared::status::StatusReader::collect(
        rig,
        &node,
        Duration::from_millis(300),
    )
    .map_err(|e| e.to_string())?;
    let l = board
        .get(Status::LOOP)
        .ok_or_else(|| format!("no loop of rig '{rig}' on status: is it running?"))?;
    next_above(l.active_version, l.last_seen_version).map_err(|e| format!("rig '{rig}': {e}"))
}

/// One above the loop's active and highest seen version — what `--version next` takes,
/// here, through the bridge or from the console — unless that is past the largest version.
pub fn next_above(active: u64, last_seen: u64) -> Result<u64, String> {
    let top = active.max(last_seen);
    if top >= crate::control::params::MAX_VERSION {
        return Err(format!(
            "no version left above {top}: publish an explicit one"
        ));
    }
    Ok(top + 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn verdicts_from_loop_status() {
        let mut s = Status::new(Status::LOOP);
        s.active_version = 1;
        s.last_seen_version = 1;
        assert_eq!(verdict(&s, 2, false), None, "not seen yet");
        s.last_seen_version = 2;
        assert_eq!(verdict(&s, 2, false), None, "seen, not active yet");
        assert_eq!(
            verdict(&s, 2, true),
            Some(Ok(())),
            "scheduled: seen and not rejected"
        );
        s.rejected_version = 2;
        s.set_message("rejected: not finite");
        assert_eq!(
            verdict(&s, 2, true),
            Some(Err("rejected: not finite".into()))
        );
        s.rejected_version = 0;
        s.active_version = 2;
        assert_eq!(verdict(&s, 2, false), Some(Ok(())));
    }
}
