//! The console's actions, one at a time on their own thread, made as the CLI makes them:
//! `params publish` (the set checked as the file would be, the loop's verdict awaited),
//! `designer identify | apply | rollback | status` (the designer's progress sent to every
//! page as it comes). Between actions the worker asks the designer for its status every few
//! seconds, so the designer panel stays current.

use super::{ConsoleArgs, Hub, Remote};
use crate::control::params::{MAX_VERSION, ParamSet};
use crate::ipc::Status;
use crate::rig::IdentSignal;
use crate::runtime::bridge::remote::{RemoteDesigner, publish_params};
use crate::runtime::process::designer::client::DesignerClient;
use crate::runtime::shared::params_client::{ParamsClient, next_above, next_version};
use serde_json::{Value, json};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::time::{Duration, Instant};

/// Longest parameter-set text accepted from a page [bytes] (what a message carries).
pub const MAX_SET_BYTES: usize = crate::ipc::payload::PARAMS_TEXT_BYTES;

/// One action, checked.
#[derive(Debug, Clone, PartialEq)]
pub enum Job {
    /// Publish a parameter set (its TOML), as version `version` (`None`: the file's; `Some(0)`:
    /// the next free one).
    Publish {
        /// The set file's text.
        text: String,
        /// The version to publish it under.
        version: Option<u64>,
    },
    /// Identify through the running loop.
    Identify {
        /// Excitation time [s].
        seconds: Option<f64>,
        /// Excitation amplitude [V].
        amplitude: Option<f64>,
        /// Signal.
        signal: Option<IdentSignal>,
    },
    /// Design from the last identification and switch on, verified.
    Apply {
        /// Target modes, 1-based.
        targets: Vec<usize>,
        /// PPF specification (as `--ppf`).
        ppf: String,
    },
    /// Restore the set before the newest.
    Rollback,
    /// The designer's state (no change to the rig).
    Status,
}

fn number(v: &Value, key: &str, max: f64) -> Result<Option<f64>, String> {
    match &v[key] {
        Value::Null => Ok(None),
        x => match x.as_f64() {
            Some(f) if f.is_finite() && f > 0.0 && f <= max => Ok(Some(f)),
            _ => Err(format!("{key} {x} must be a number in (0, {max}]")),
        },
    }
}

impl Job {
    /// The action `op` with its JSON body, checked as the CLI checks its options.
    pub fn parse(op: &str, body: &Value) -> Result<Job, String> {
        if !(body.is_object() || body.is_null()) {
            return Err(format!("{op}: the body must be a JSON object"));
        }
        match op {
            "publish" => {
                let text = body["text"].as_str().ok_or("publish: no set text")?;
                if text.len() > MAX_SET_BYTES {
                    return Err(format!("publish: the set is over {MAX_SET_BYTES} bytes"));
                }
                ParamSet::from_toml_str(text, "the uploaded set").map_err(|e| e.to_string())?;
                let version = match &body["version"] {
                    Value::Null => None,
                    Value::String(s) if s == "next" => Some(0),
                    v => Some(
                        v.as_u64()
                            .filter(|n| (1..=MAX_VERSION).contains(n))
                            .ok_or_else(|| {
                                format!("publish: version {v}: a number 1 … 2^53, or \"next\"")
                            })?,
                    ),
                };
                Ok(Job::Publish {
                    text: text.to_string(),
                    version,
                })
            }
            "identify" => Ok(Job::Identify {
                seconds: number(body, "seconds", 3600.0)?,
                amplitude: number(body, "amplitude", 100.0)?,
                signal: match &body["signal"] {
                    Value::Null => None,
                    Value::String(s) if s.is_empty() => None,
                    Value::String(s) => Some(s.parse().map_err(|e| format!("signal: {e}"))?),
                    v => return Err(format!("identify: signal {v} must be a string")),
                },
            }),
            "apply" => {
                let t = body["targets"].as_array().ok_or("apply: no targets")?;
                let targets = t
                    .iter()
                    .map(|x| {
                        x.as_u64()
                            .filter(|m| (1..=64).contains(m))
                            .map(|m| m as usize)
                    })
                    .collect::<Option<Vec<_>>>()
                    .filter(|v| !v.is_empty() && v.len() <= crate::ipc::MAX_MODAL)
                    .ok_or("apply: targets must be 1 … 64 modes, 1-based, at least one")?;
                let ppf = match &body["ppf"] {
                    Value::Null => "auto",
                    Value::String(s) => s.as_str(),
                    v => return Err(format!("apply: ppf {v} must be a string")),
                };
                if ppf.len() > 200 || !ppf.chars().all(|c| c.is_ascii_graphic()) {
                    return Err("apply: ppf must be a short ASCII specification".into());
                }
                Ok(Job::Apply {
                    targets,
                    ppf: ppf.to_string(),
                })
            }
            "rollback" => Ok(Job::Rollback),
            "status" => Ok(Job::Status),
            _ => Err(format!("no action '{op}'")),
        }
    }

    /// The op's name.
    pub fn op(&self) -> &'static str {
        match self {
            Job::Publish { .. } => "publish",
            Job::Identify { .. } => "identify",
            Job::Apply { .. } => "apply",
            Job::Rollback => "rollback",
            Job::Status => "status",
        }
    }

    /// Whether it changes the rig (needs the token).
    pub fn changes_rig(&self) -> bool {
        !matches!(self, Job::Status)
    }
}

/// The worker's queue: one action that changes the rig at a time.
#[derive(Clone)]
pub struct Jobs {
    tx: SyncSender<Job>,
    busy: Arc<AtomicBool>,
}

impl Jobs {
    /// Queues `job`; an error when another that changes the rig is still running (or the
    /// queue is full).
    pub fn submit(&self, job: Job) -> Result<(), String> {
        let changes = job.changes_rig();
        if changes && self.busy.swap(true, Ordering::AcqRel) {
            return Err(format!("{}: another action is still running", job.op()));
        }
        self.tx.try_send(job).map_err(|e| {
            if changes {
                self.busy.store(false, Ordering::Release);
            }
            match e {
                TrySendError::Full(j) => format!("{}: the console is busy", j.op()),
                TrySendError::Disconnected(j) => format!("{}: the console is stopping", j.op()),
            }
        })
    }
}

/// Starts the worker.
pub fn start(args: &ConsoleArgs, hub: Arc<Hub>) -> Jobs {
    let (tx, rx) = std::sync::mpsc::sync_channel(4);
    let args = args.clone();
    let busy = Arc::new(AtomicBool::new(false));
    let b = busy.clone();
    let _ = std::thread::Builder::new()
        .name("console-actions".into())
        .spawn(move || worker(&args, &hub, &rx, &b));
    Jobs { tx, busy }
}

fn worker(args: &ConsoleArgs, hub: &Hub, rx: &Receiver<Job>, busy: &AtomicBool) {
    let mut last_status = Instant::now() - Duration::from_secs(60);
    while !hub.stopping() {
        let job = match rx.recv_timeout(Duration::from_millis(200)) {
            Ok(j) => j,
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                if last_status.elapsed() < Duration::from_secs(3) || !designer_up(hub) {
                    continue;
                }
                Job::Status
            }
            Err(_) => return,
        };
        if job == Job::Status {
            last_status = Instant::now();
        }
        let r = run_job(args, hub, &job);
        // free before the pages hear of the end: the next action may follow at once
        busy.store(false, Ordering::Release);
        report(hub, &job, r);
        if job.changes_rig() {
            let r = run_job(args, hub, &Job::Status);
            report(hub, &Job::Status, r);
        }
    }
}

/// Whether a designer is on the rig's status (asking one that is not would wait 5 s).
fn designer_up(hub: &Hub) -> bool {
    hub.latest("processes").is_some_and(|p| {
        p["status"]
            .as_array()
            .is_some_and(|a| a.iter().any(|s| s["source"] == "designer"))
    })
}

fn run_job(args: &ConsoleArgs, hub: &Hub, job: &Job) -> Result<Value, String> {
    if *job != Job::Status {
        let op = job.op();
        hub.send(
            "action",
            &json!({"type": "action", "op": op, "state": "running"}),
            true,
        );
        eprintln!("console: {op} started");
    }
    match job {
        Job::Publish { text, version } => publish(args, hub, text, *version),
        _ => designer(args, hub, job),
    }
}

/// Tells every page how `job` ended (a status poll: the designer panel).
fn report(hub: &Hub, job: &Job, r: Result<Value, String>) {
    let op = job.op();
    let m = match (job, r) {
        (Job::Status, Ok(v)) => {
            return hub.send("designer", &json!({"type": "designer", "status": v}), true);
        }
        (Job::Status, Err(e)) => {
            return hub.send("designer", &json!({"type": "designer", "error": e}), true);
        }
        (_, Ok(v)) => {
            eprintln!("console: {op} done");
            json!({"type": "action", "op": op, "state": "done", "result": v})
        }
        (_, Err(e)) => {
            eprintln!("console: {op} failed: {e}");
            json!({"type": "action", "op": op, "state": "failed", "error": e})
        }
    };
    hub.send("action", &m, true);
}

fn signing(
    r: &Remote,
) -> Result<(crate::runtime::bridge::auth::Credentials, Option<String>), String> {
    r.signing.clone().ok_or_else(|| {
        "a write through the bridge is signed: start the console with --credentials".into()
    })
}

fn designer(args: &ConsoleArgs, hub: &Hub, job: &Job) -> Result<Value, String> {
    let req = match job {
        Job::Identify {
            seconds,
            amplitude,
            signal,
        } => {
            json!({"op": "identify", "seconds": seconds, "amplitude_v": amplitude, "signal": signal})
        }
        Job::Apply { targets, ppf } => json!({"op": "apply", "frd": null, "targets": targets,
            "ppf": ppf, "verify": true, "min_coherence": 0.3, "allow_low_coherence": false}),
        Job::Rollback => json!({"op": "rollback"}),
        _ => json!({"op": "status"}),
    };
    let mut client = match &args.remote {
        Some(r) => {
            let (creds, user) = signing(r)?;
            let link = RemoteDesigner::new(r.connect(&args.rig)?, creds, user)
                .map_err(|e| e.to_string())?;
            DesignerClient::over(&args.rig, Box::new(link))
        }
        None => DesignerClient::new(&args.rig).map_err(|e| e.to_string())?,
    };
    let op = job.op();
    let quiet = *job == Job::Status;
    client
        .call(&req, |p| {
            if !quiet {
                hub.send(
                    "action",
                    &json!({"type": "action", "op": op, "state": "running",
                    "done": p.done, "total": p.total, "progress": p.body}),
                    true,
                );
            }
        })
        .map_err(|e| e.to_string())
}

fn publish(
    args: &ConsoleArgs,
    hub: &Hub,
    text: &str,
    version: Option<u64>,
) -> Result<Value, String> {
    let mut set = ParamSet::from_toml_str(text, "the uploaded set").map_err(|e| e.to_string())?;
    let wait = Duration::from_secs(5);
    if let Some(v) = version {
        set.version = match v {
            0 => match &args.remote {
                None => next_version(&args.rig)?,
                Some(_) => next_from(hub)?,
            },
            v => v,
        };
    }
    let ok = match &args.remote {
        Some(r) => {
            let (creds, user) = signing(r)?;
            publish_params(
                &r.connect(&args.rig)?,
                &set,
                0,
                &creds,
                user.as_deref(),
                wait,
            )
        }
        None => ParamsClient::new(
            &args.rig,
            &format!("modalrt-console-params-{}", std::process::id()),
        )
        .map_err(|e| e.to_string())?
        .publish(&set, 0, wait),
    }
    .map_err(|e| e.to_string())?;
    Ok(json!({"version": ok.version, "message": ok.message}))
}

/// The next free version from the loop's status as the feed last saw it.
fn next_from(hub: &Hub) -> Result<u64, String> {
    let p = hub.latest("params").ok_or("no status from the loop yet")?;
    let (a, s) = (p["active"].as_u64(), p["last_seen"].as_u64());
    match (a, s) {
        (Some(a), Some(s)) => next_above(a, s),
        _ => Err(format!("no loop on status (source {})", Status::LOOP)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn actions_are_checked_as_the_cli_checks_them() {
        assert_eq!(Job::parse("rollback", &json!({})), Ok(Job::Rollback));
        let a = Job::parse("apply", &json!({"targets": [3], "ppf": "auto"})).unwrap();
        assert_eq!(
            a,
            Job::Apply {
                targets: vec![3],
                ppf: "auto".into()
            }
        );
        for bad in [
            json!({"targets": []}),
            json!({"targets": [0]}),
            json!({"targets": ["3"]}),
            json!({"targets": [3], "ppf": "a b"}),
        ] {
            assert!(Job::parse("apply", &bad).is_err(), "{bad}");
        }
        let i = Job::parse("identify", &json!({"seconds": 20.0, "signal": "random"})).unwrap();
        assert_eq!(
            i,
            Job::Identify {
                seconds: Some(20.0),
                amplitude: None,
                signal: Some(IdentSignal::Random)
            }
        );
        for bad in [
            json!({"seconds": -1}),
            json!({"seconds": 1e9}),
            json!({"amplitude": "x"}),
            json!({"signal": "chirp"}),
        ] {
            assert!(Job::parse("identify", &bad).is_err(), "{bad}");
        }
        assert!(Job::parse("publish", &json!({"text": "not toml ["})).is_err());
        assert!(Job::parse("publish", &json!({"text": "x".repeat(MAX_SET_BYTES + 1)})).is_err());
        assert!(Job::parse("reboot", &json!({})).is_err());
        assert!(Job::parse("rollback", &json!([1, 2])).is_err());
        assert!(Job::parse("identify", &json!({"signal": 5})).is_err());
        assert!(Job::parse("apply", &json!({"targets": [3], "ppf": 123})).is_err());
        assert!(!Job::Status.changes_rig() && Job::Rollback.changes_rig());
    }
}
