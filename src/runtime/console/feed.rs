//! The console's feed thread: the rig's samples and commands joined into rows for the view
//! (as the logger joins them), parameter sets, status; and, on a clock, the messages every page
//! gets — strip points every 100 ms, spectra, processes, parameters and the log every second.

use super::{ConsoleArgs, Hub, lock};
use crate::ipc::{Command, Endpoints, ParamsMsg, Sample, Status};
use crate::log::Row;
use crate::runtime::process::logger::{Feed, RigFeed};
use crate::runtime::shared::joiner::{Arrival, Joiner};
use crate::runtime::shared::status::{StatusBoard, status_json};
use serde_json::{Value, json};
use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// Rows wait this many newer samples for their command (0.2 s).
const JOIN_WINDOW: u64 = 2_000;
/// Parameter sets the page lists.
const HISTORY: usize = 16;
/// Files of the log directory listed at most.
const MAX_FILES: usize = 64;

/// Starts the feed thread; the rig's subscriptions are made in it (iceoryx2 ports stay on
/// their thread), and their failure is returned here.
pub fn spawn(
    args: &ConsoleArgs,
    hub: std::sync::Arc<Hub>,
) -> Result<std::thread::JoinHandle<()>, String> {
    let (tx, rx) = std::sync::mpsc::channel();
    let args = args.clone();
    let h = std::thread::Builder::new()
        .name("console-feed".into())
        .spawn(move || match open(&args) {
            Ok(mut f) => {
                let _ = tx.send(Ok(()));
                run(f.as_mut(), &hub);
            }
            Err(e) => {
                let _ = tx.send(Err(e));
            }
        })
        .map_err(|e| format!("thread: {e}"))?;
    match rx.recv_timeout(Duration::from_secs(15)) {
        Ok(Ok(())) => Ok(h),
        Ok(Err(e)) => Err(e),
        Err(_) => Err("no feed within 15 s".into()),
    }
}

fn open(args: &ConsoleArgs) -> Result<Box<dyn Feed>, String> {
    match &args.remote {
        Some(r) => {
            let rig = r.connect(&args.rig)?;
            let f =
                crate::runtime::bridge::remote::RemoteFeed::new(&rig).map_err(|e| e.to_string())?;
            Ok(Box::new(Owned {
                _owner: rig,
                feed: f,
            }))
        }
        None => {
            let node = format!("modalrt-console-{}", std::process::id());
            let ep = Endpoints::new(&args.rig, &node).map_err(|e| e.to_string())?;
            let f = RigFeed::open(&ep, false).map_err(|e| e.to_string())?;
            Ok(Box::new(Owned {
                _owner: ep,
                feed: f,
            }))
        }
    }
}

/// A feed and what must outlive it (the iceoryx2 node of its ports, the Zenoh session of its
/// subscriptions).
struct Owned<K, F> {
    // dropped first: the ports before their node
    feed: F,
    _owner: K,
}

impl<K, F: Feed> Feed for Owned<K, F> {
    fn samples(&mut self, out: &mut Vec<Sample>) {
        self.feed.samples(out)
    }
    fn commands(&mut self, out: &mut Vec<Command>) {
        self.feed.commands(out)
    }
    fn params(&mut self, out: &mut Vec<ParamsMsg>) {
        self.feed.params(out)
    }
    fn status(&mut self, out: &mut Vec<Status>) {
        self.feed.status(out)
    }
}

/// What the feed keeps besides the view.
#[derive(Default)]
struct Side {
    board: StatusBoard,
    sets: VecDeque<Value>,
    joiner: Option<Joiner>,
    rows: Vec<Row>,
}

/// Runs until the hub stops.
pub fn run(feed: &mut dyn Feed, hub: &Hub) {
    let mut side = Side::default();
    let (mut samples, mut commands, mut params, mut status) = (vec![], vec![], vec![], vec![]);
    let (mut fast, mut slow) = (Instant::now(), Instant::now());
    while !hub.stopping() {
        feed.commands(&mut commands);
        feed.samples(&mut samples);
        feed.params(&mut params);
        feed.status(&mut status);
        take(&mut side, hub, &mut samples, &mut commands);
        for m in params.drain(..) {
            side.sets.push_back(set_json(&m));
            while side.sets.len() > HISTORY {
                side.sets.pop_front();
            }
        }
        for s in status.drain(..) {
            side.board.offer(s);
        }
        if fast.elapsed() >= Duration::from_millis(100) {
            fast = Instant::now();
            let strip = lock(&hub.view).strip(false);
            hub.send("strip", &strip, false);
        }
        if slow.elapsed() >= Duration::from_secs(1) {
            slow = Instant::now();
            publish_slow(&side, hub);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Joins what arrived and hands the rows to the view.
fn take(side: &mut Side, hub: &Hub, samples: &mut Vec<Sample>, commands: &mut Vec<Command>) {
    let mut v = lock(&hub.view);
    let j = side
        .joiner
        .get_or_insert_with(|| Joiner::new(None, JOIN_WINDOW));
    for c in commands.drain(..) {
        if c.excitation_id != 0 {
            v.excited(c.seq);
        }
        j.push_command(c);
    }
    for s in samples.drain(..) {
        if let Arrival::Gap { first, len } = j.push_sample(s, &mut side.rows) {
            for r in side.rows.drain(..) {
                v.push(&r);
            }
            v.gap(first, len);
        }
    }
    j.pop_ready(false, &mut side.rows);
    for r in side.rows.drain(..) {
        v.push(&r);
    }
}

/// A published set as the parameters panel lists it.
fn set_json(m: &ParamsMsg) -> Value {
    let p = m.to_params();
    let ch: Vec<Value> = p
        .channels
        .iter()
        .map(|c| {
            json!({"name": c.name, "target_hz": c.target_hz, "tu": c.tu, "ty": c.ty,
            "b": c.b, "a": c.a})
        })
        .collect();
    json!({"version": p.version, "activate_at": m.activate_at_seq, "rate_hz": p.rate_hz,
        "limit_v": p.actuator_limit_v, "channels": ch})
}

fn publish_slow(side: &Side, hub: &Hub) {
    let (spectra, hist, lost, newest) = {
        let mut v = lock(&hub.view);
        (v.spectra(), v.take_histogram(), v.lost, v.newest)
    };
    hub.send("spectra", &spectra, true);
    let procs: Vec<Value> = side.board.all().iter().map(status_json).collect();
    let floor = crate::runtime::tools::doctor::saved_floor()
        .map(|(f, from)| json!({"miss_fraction": f, "from": from}));
    hub.send(
        "processes",
        &json!({"type": "processes", "status": procs, "floor": floor, "histogram": hist,
            "console": {"lost": lost, "newest": newest}}),
        true,
    );
    let lp = side.board.get(Status::LOOP);
    hub.send(
        "params",
        &json!({"type": "params", "active": lp.map(|s| s.active_version),
            "last_seen": lp.map(|s| s.last_seen_version),
            "rejected": lp.map(|s| s.rejected_version), "message": lp.map(|s| s.message()),
            "sets": side.sets}),
        true,
    );
    hub.send("log", &log_json(side.board.get(Status::LOGGER)), true);
}

/// The log panel: the logger's file, its size, rows and gaps, and the directory's files.
fn log_json(s: Option<&Status>) -> Value {
    let Some(s) = s else {
        return json!({"type": "log", "running": false});
    };
    let msg = s.message();
    let path = msg
        .strip_prefix("logging to ")
        .and_then(|r| r.rsplit_once(" ("))
        .map(|(p, _)| std::path::PathBuf::from(p));
    let dir = path
        .as_ref()
        .and_then(|p| p.parent().map(|d| d.to_path_buf()));
    let files: Vec<Value> = dir
        .as_ref()
        .and_then(|d| std::fs::read_dir(d).ok())
        .into_iter()
        .flatten()
        .flatten()
        .take(MAX_FILES)
        .filter_map(|e| {
            let m = e.metadata().ok()?;
            m.is_file()
                .then(|| json!({"name": e.file_name().to_string_lossy(), "bytes": m.len()}))
        })
        .collect();
    json!({"type": "log", "running": true, "message": msg, "file": path, "dir": dir,
        "files": files, "rows": s.cycles, "gaps": s.misses, "gap_samples": s.gaps,
        "last_seq": s.last_seq})
}
