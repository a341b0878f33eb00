//! The Zenoh bridge: a rig beyond its machine (docs/bridge.md).
//!
//! - [`wire`]: the block format (pure) — what crosses the network, decodable with numpy alone.
//! - [`auth`]: credentials and signed writes (pure).
//! - [`service`]: `modalrt-bridge`, a subscriber of the rig like the logger (the real-time
//!   processes never wait for it), publishing under `modalrt/<rig>/…` on Zenoh and taking
//!   signed parameter sets and designer requests into the rig.
//! - [`remote`]: the other side — what `status`, `params publish`, `designer`, `log record`
//!   run with `--remote tcp/<host>:<port>`.
//!
//! Zenoh sessions are opened here only, from [`session_config`]: no multicast scouting, no
//! gossip, listening only where configured (loopback by default).

pub mod auth;
pub mod remote;
pub mod service;
pub mod wire;

use crate::ipc::{Command, DesignerReply, DesignerRequest, ParamsMsg, Sample, Status};
use wire::{Record, Stream};

// SAFETY (all six): the payloads are `repr(C)`, `Copy`, made of integers, floats and byte
// arrays only, with no padding (`ipc::layout`'s test checks every byte is a field or
// alignment padding, and `records_have_no_padding` below that there is none).
unsafe impl Record for Sample {
    const STREAM: Stream = Stream::Samples;
    const TYPE_NAME: &'static str = "modalrt::Sample_v1";
}
unsafe impl Record for Command {
    const STREAM: Stream = Stream::Commands;
    const TYPE_NAME: &'static str = "modalrt::Command_v4";
}
unsafe impl Record for Status {
    const STREAM: Stream = Stream::Status;
    const TYPE_NAME: &'static str = "modalrt::Status_v4";
}
unsafe impl Record for ParamsMsg {
    const STREAM: Stream = Stream::Params;
    const TYPE_NAME: &'static str = "modalrt::Params_v3";
}
unsafe impl Record for DesignerReply {
    const STREAM: Stream = Stream::DesignerReplies;
    const TYPE_NAME: &'static str = "modalrt::DesignerReply_v1";
}
unsafe impl Record for DesignerRequest {
    const STREAM: Stream = Stream::DesignerRequests;
    const TYPE_NAME: &'static str = "modalrt::DesignerRequest_v1";
}

/// Why a Zenoh session could not be opened or used.
#[derive(Debug, thiserror::Error)]
pub enum ZenohError {
    /// The configuration was refused.
    #[error("zenoh configuration: {0}")]
    Config(String),
    /// Opening the session failed (nothing listening there, a port taken, credentials refused).
    #[error("zenoh session on {endpoint}: {message}")]
    Open {
        /// Where.
        endpoint: String,
        /// Zenoh's error.
        message: String,
    },
    /// Declaring a publisher, subscriber or queryable failed.
    #[error("zenoh: {0}")]
    Declare(String),
}

/// Who the session is.
pub enum Role<'a> {
    /// The bridge: listens on `listen`; `dictionary` (a credentials file) makes peers
    /// authenticate to connect at all.
    Bridge {
        /// The rig (its keys are all a peer may touch).
        rig: &'a str,
        /// Endpoints to listen on.
        listen: &'a [String],
        /// Zenoh's user/password dictionary, when reads are authenticated.
        dictionary: Option<&'a std::path::Path>,
    },
    /// A remote client: connects to `endpoint`, with Zenoh user/password when given.
    Client {
        /// The bridge's endpoint.
        endpoint: &'a str,
        /// User and password for a bridge with authenticated reads.
        login: Option<(&'a str, &'a str)>,
    },
}

/// The Zenoh configuration of a session: no scouting, no gossip, only the listed endpoints.
pub fn session_config(role: &Role<'_>) -> Result<zenoh::Config, ZenohError> {
    let json = |v: &serde_json::Value| v.to_string();
    let mut c = zenoh::Config::default();
    let mut set = |k: &str, v: String| {
        c.insert_json5(k, &v)
            .map_err(|e| ZenohError::Config(format!("{k} = {v}: {e}")))
    };
    set("scouting/multicast/enabled", "false".into())?;
    set("scouting/gossip/enabled", "false".into())?;
    set("adminspace/enabled", "false".into())?;
    match role {
        Role::Bridge {
            rig,
            listen,
            dictionary,
        } => {
            set("mode", "\"peer\"".into())?;
            set("access_control", access_control(rig).to_string())?;
            set("listen/endpoints", json(&serde_json::json!(listen)))?;
            set("connect/endpoints", "[]".into())?;
            // a loaded host may hold Zenoh's TX task for a while: a deeper queue (16 batches,
            // ≈ 0.7 s of samples and commands) and up to 50 ms before a block is dropped — the
            // forwarder blocks at most that long, far below its iceoryx2 buffer (1.6 s)
            set("transport/link/tx/queue/size/data", "16".into())?;
            set(
                "transport/link/tx/queue/congestion_control/drop/wait_before_drop",
                "50000".into(),
            )?;
            // a peer cannot make the bridge reassemble more than this
            set(
                "transport/link/rx/max_message_size",
                service::MAX_MESSAGE_BYTES.to_string(),
            )?;
            if let Some(d) = dictionary {
                let p = d.display().to_string();
                set("transport/auth/usrpwd/dictionary_file", json(&p.into()))?;
            }
        }
        Role::Client { endpoint, login } => {
            set("mode", "\"client\"".into())?;
            set("connect/endpoints", json(&serde_json::json!([endpoint])))?;
            set("listen/endpoints", "[]".into())?;
            set("connect/timeout_ms", "3000".into())?;
            // the largest answer: a designer file
            let max = remote::MAX_FILE_BYTES + 4096;
            set("transport/link/rx/max_message_size", max.to_string())?;
            if let Some((u, p)) = login {
                set("transport/auth/usrpwd/user", json(&(*u).into()))?;
                set("transport/auth/usrpwd/password", json(&(*p).into()))?;
            }
        }
    }
    Ok(c)
}

/// What a remote peer may do through the bridge's session: subscribe and query under
/// `modalrt/<rig>/`, and receive the bridge's puts and replies — nothing else. A peer cannot
/// put (forge a block other clients would read), declare a queryable (answer another's query
/// or write in the bridge's stead), or reply; Zenoh drops those at the bridge's ingress.
pub fn access_control(rig: &str) -> serde_json::Value {
    let keys = [format!("modalrt/{rig}/**")];
    serde_json::json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": [
            {"id": "peer_reads", "flows": ["ingress"], "permission": "allow",
             "messages": ["declare_subscriber", "query"], "key_exprs": keys},
            {"id": "bridge_sends", "flows": ["egress"], "permission": "allow",
             "messages": ["put", "reply", "declare_queryable", "declare_subscriber"],
             "key_exprs": keys},
        ],
        "subjects": [{"id": "anyone"}],
        "policies": [{"id": "bridge", "rules": ["peer_reads", "bridge_sends"], "subjects": ["anyone"]}],
    })
}

/// Opens a Zenoh session as `role`.
pub fn open(role: &Role<'_>) -> Result<zenoh::Session, ZenohError> {
    use zenoh::Wait;
    let (endpoint, hint) = match role {
        Role::Bridge { listen, .. } => (listen.join(", "), ""),
        Role::Client { endpoint, login } => (
            endpoint.to_string(),
            match login {
                None => {
                    " — is a bridge listening there? one that authenticates reads wants --credentials FILE --login"
                }
                Some(_) => " — is a bridge listening there, and are the user and secret its own?",
            },
        ),
    };
    let cfg = session_config(role)?;
    zenoh::open(cfg).wait().map_err(|e| ZenohError::Open {
        endpoint,
        message: zenoh_message(&e) + hint,
    })
}

/// Zenoh's error without the source location it appends (`… at /…/orchestrator.rs:388.`).
pub fn zenoh_message(e: &zenoh::Error) -> String {
    let m = e.to_string();
    match m.rfind(" at /") {
        Some(i) => m[..i].trim_end_matches('.').to_string(),
        None => m,
    }
}

#[cfg(test)]
mod tests {
    use crate::ipc::layout::types;

    #[test]
    fn every_type_name_fits_the_header_whole() {
        use super::wire::{Record, TYPE_NAME_BYTES};
        use crate::ipc::*;
        for n in [
            Sample::TYPE_NAME,
            Command::TYPE_NAME,
            Status::TYPE_NAME,
            ParamsMsg::TYPE_NAME,
            DesignerReply::TYPE_NAME,
            DesignerRequest::TYPE_NAME,
        ] {
            assert!(
                n.len() < TYPE_NAME_BYTES,
                "{n} would be cut (a NUL must follow it)"
            );
        }
    }

    #[test]
    fn records_have_no_padding() {
        // a padding byte would go on the wire uninitialised: every record is fields end to end
        let all = types();
        let size_of = |e: &str| match e {
            "u8" => 1,
            "u32" => 4,
            "f64" | "u64" => 8,
            o => all.iter().find(|t| t.type_name == o).map_or(0, |t| t.size),
        };
        for name in [
            "modalrt::Sample_v1",
            "modalrt::Command_v4",
            "modalrt::Status_v4",
            "modalrt::Params_v3",
        ] {
            let t = all.iter().find(|t| t.type_name == name).expect(name);
            let fields: usize = t.fields.iter().map(|f| size_of(f.elem) * f.count).sum();
            assert_eq!(
                fields,
                t.size,
                "{name} has {} padding bytes",
                t.size - fields
            );
        }
        use crate::ipc::{DesignerReply, DesignerRequest};
        use std::mem::size_of as sz;
        let body = crate::ipc::designer_msg::BODY_BYTES;
        assert_eq!(sz::<DesignerRequest>(), 4 + 4 + 8 + body);
        assert_eq!(sz::<DesignerReply>(), 4 + 4 + 8 + 8 + 8 + 4 + 4 + body);
    }
}
