//! The verdict on a run, one line at its end (`up`, `demo`): what the loop missed — against
//! the machine's own floor when it is known —, the watchdog's trips, the log's gaps and what it
//! lacks, the restarts and the processes given up on; `clean`, `degraded: …` or `invalid: …`
//! by the thresholds of the rig file's `[verdict]`. A pure function of the run's counts.

pub use crate::rig::VerdictConfig;
use serde::Serialize;

/// What a run did, as counted by its processes.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunFacts {
    /// Lockstep clock (a miss then means a loop that hung).
    pub lockstep: bool,
    /// Samples the run was asked for (`--seconds` × rate), if it was.
    pub expected: Option<u64>,
    /// Samples io published (none: io did not say — killed).
    pub published: Option<u64>,
    /// io's deadline misses.
    pub misses: u64,
    /// io's watchdog trips.
    pub watchdog_trips: u64,
    /// io's ticks more than a period late (io itself held off: stopped, starved): timing
    /// degraded even where every command was in time.
    pub late_ticks: u64,
    /// The log's account, when there was a logger.
    pub log: Option<LogFacts>,
    /// Process restarts.
    pub restarts: u64,
    /// Processes given up on, each with why.
    pub given_up: Vec<String>,
    /// The machine's floor: the fraction of a bare SCHED_FIFO timer's wake-ups later than a
    /// period, and where it comes from.
    pub floor: Option<(f64, String)>,
    /// Why the run ended with an error, if it did.
    pub error: Option<String>,
}

/// The log's account of a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LogFacts {
    /// Samples in explicit gap records.
    pub gap_samples: u64,
    /// Gap records.
    pub gap_records: u64,
    /// Samples lost with damaged chunks.
    pub unaccounted: u64,
    /// Samples io published that the log never accounted for.
    pub missing_at_end: u64,
}

/// How a run went.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Grade {
    /// Nothing to report.
    Clean,
    /// It ran, with something to know about.
    Degraded,
    /// Its data cannot be taken as the design's behaviour (or the log is not whole).
    Invalid,
}

/// The verdict: its grade, its reasons, the line that says it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Verdict {
    /// Clean, degraded or invalid.
    pub grade: Grade,
    /// Why not clean.
    pub reasons: Vec<String>,
    /// `run: clean — …` / `run: degraded: … — …`.
    pub line: String,
}

/// "1 trip", "2 trips".
fn counted(n: u64, what: &str) -> String {
    format!("{n} {what}{}", if n == 1 { "" } else { "s" })
}

fn ratio_text(misses: u64, n: u64, floor: &Option<(f64, String)>, lockstep: bool) -> String {
    let r = misses as f64 / n.max(1) as f64;
    if lockstep {
        return format!("{misses} deadline misses (lockstep: no clock, no floor)");
    }
    let mut s = match misses {
        0 => "0 deadline misses".to_string(),
        _ => format!("{misses} deadline misses ({r:.1e})"),
    };
    match floor {
        Some((f, from)) if *f > 0.0 => {
            s += &format!(", {:.1}× the machine's floor {f:.1e} ({from})", r / f)
        }
        Some((_, from)) => s += &format!(", the machine's floor 0 ({from})"),
        None => s += ", the machine's floor unknown (`modalrt doctor`, or `up --floor-seconds`)",
    }
    s
}

/// The loop's deadline misses: invalid in lockstep or above `miss_invalid`, degraded above
/// `miss_degraded` (said to be within the machine's floor when they are).
fn judge_misses(
    f: &RunFacts,
    t: &VerdictConfig,
    miss: f64,
    (bad, meh): (&mut Vec<String>, &mut Vec<String>),
) {
    if f.lockstep && f.misses > 0 {
        bad.push(format!("{} misses in lockstep: the loop hung", f.misses));
    } else if miss > t.miss_invalid {
        bad.push(format!(
            "the loop missed {:.1} % of its deadlines",
            100.0 * miss
        ));
    } else if miss > t.miss_degraded {
        meh.push(format!(
            "the loop missed {:.2} % of its deadlines{}",
            100.0 * miss,
            host_note(miss, f)
        ));
    }
    let late = f.late_ticks as f64 / f.published.unwrap_or(0).max(1) as f64;
    if !f.lockstep && late > t.miss_degraded {
        meh.push(format!(
            "io ticked more than a period late {} times ({:.2} %){}",
            f.late_ticks,
            100.0 * late,
            host_note(late, f)
        ));
    }
}

/// Misses or late ticks within the machine's own floor say more of the host than of the rig.
fn host_note(rate: f64, f: &RunFacts) -> &'static str {
    match &f.floor {
        Some((floor, _)) if rate <= *floor => " (no more than this machine's own floor: its load)",
        _ => "",
    }
}

/// Judges a run.
pub fn judge(f: &RunFacts, t: &VerdictConfig) -> Verdict {
    let n = f.published.unwrap_or(0);
    let miss = f.misses as f64 / n.max(1) as f64;
    let (mut bad, mut meh): (Vec<String>, Vec<String>) = (Vec::new(), Vec::new());
    if let Some(e) = &f.error {
        bad.push(e.clone());
    }
    match f.published {
        None => bad.push("io did not report what it published (killed?)".into()),
        Some(p) if f.expected.is_some_and(|e| p * 100 < e * 99) => bad.push(format!(
            "io published {p} of the {} samples asked for",
            f.expected.unwrap_or(0)
        )),
        _ => {}
    }
    judge_misses(f, t, miss, (&mut bad, &mut meh));
    if f.watchdog_trips > 0 {
        meh.push(counted(f.watchdog_trips, "watchdog trip"));
    }
    if let Some(l) = &f.log {
        if l.missing_at_end + l.unaccounted > 0 {
            bad.push(format!(
                "the log lacks {} samples ({} at the end, {} in damaged chunks)",
                l.missing_at_end + l.unaccounted,
                l.missing_at_end,
                l.unaccounted
            ));
        }
        if l.gap_records > 0 {
            meh.push(format!(
                "{} samples in {}",
                l.gap_samples,
                counted(l.gap_records, "log gap")
            ));
        }
    }
    if f.restarts > 0 {
        meh.push(counted(f.restarts, "process restart"));
    }
    meh.extend(f.given_up.iter().map(|g| format!("gave up on {g}")));
    let grade = match (bad.is_empty(), meh.is_empty()) {
        (false, _) => Grade::Invalid,
        (true, false) => Grade::Degraded,
        (true, true) => Grade::Clean,
    };
    let counts = format!(
        "{n} samples, {}, {}, {}, {}",
        ratio_text(f.misses, n, &f.floor, f.lockstep),
        counted(f.watchdog_trips, "watchdog trip"),
        f.log.map_or("no log".into(), |l| format!(
            "{} samples in log gaps",
            l.gap_samples
        )),
        counted(f.restarts, "restart")
    );
    let reasons: Vec<String> = bad.into_iter().chain(meh).collect();
    let line = match grade {
        Grade::Clean => format!("run: clean — {counts}"),
        Grade::Degraded => format!("run: degraded: {} — {counts}", reasons.join("; ")),
        Grade::Invalid => format!("run: invalid: {} — {counts}", reasons.join("; ")),
    };
    Verdict {
        grade,
        reasons,
        line,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(published: u64, misses: u64) -> RunFacts {
        RunFacts {
            expected: Some(published),
            published: Some(published),
            misses,
            log: Some(LogFacts::default()),
            ..Default::default()
        }
    }

    #[test]
    fn io_held_off_is_degraded_even_when_every_command_was_in_time() {
        let mut f = run(100_000, 0);
        f.late_ticks = 9_000; // io SIGSTOPped 0.3 s three times, then caught up
        let v = judge(&f, &VerdictConfig::default());
        assert_eq!(v.grade, Grade::Degraded, "{}", v.line);
        assert!(
            v.line
                .contains("io ticked more than a period late 9000 times (9.00 %)"),
            "{}",
            v.line
        );
        f.late_ticks = 10; // 1e-4: at the threshold, not above it
        assert_eq!(judge(&f, &VerdictConfig::default()).grade, Grade::Clean);
        f.late_ticks = 11;
        f.floor = Some((1e-3, "measured".into()));
        let v = judge(&f, &VerdictConfig::default());
        assert!(v.line.contains("own floor"), "{}", v.line);
        f.lockstep = true; // no clock to be late for
        f.late_ticks = 9_000;
        assert_eq!(judge(&f, &VerdictConfig::default()).grade, Grade::Clean);
    }

    #[test]
    fn clean_degraded_and_invalid_by_the_thresholds() {
        let t = VerdictConfig::default();
        let v = judge(&run(600_000, 12), &t);
        assert_eq!(v.grade, Grade::Clean, "{}", v.line);
        assert!(
            v.line
                .starts_with("run: clean — 600000 samples, 12 deadline misses (2.0e-5)"),
            "{}",
            v.line
        );
        // the run: 843 258 misses in 1 998 199, 502 trips, a 13 286-sample gap
        let mut f = run(1_998_199, 843_258);
        f.watchdog_trips = 502;
        f.log = Some(LogFacts {
            gap_samples: 13_286,
            gap_records: 1,
            ..Default::default()
        });
        f.floor = Some((1.1e-2, "doctor, 3 min ago".into()));
        let v = judge(&f, &t);
        assert_eq!(v.grade, Grade::Invalid);
        assert!(v.line.starts_with("run: invalid: the loop missed 42.2 % of its deadlines; 502 watchdog trips; 13286 samples in 1 log gap"), "{}", v.line);
        assert!(
            v.line
                .contains("38.4× the machine's floor 1.1e-2 (doctor, 3 min ago)"),
            "{}",
            v.line
        );
        let mut f = run(100_000, 50);
        f.restarts = 1;
        let v = judge(&f, &t);
        assert_eq!(v.grade, Grade::Degraded, "{}", v.line);
        assert!(v.reasons.iter().any(|r| r.contains("0.05 %")), "{v:?}");
    }

    #[test]
    fn lockstep_misses_an_incomplete_log_and_a_short_run_are_invalid() {
        let t = VerdictConfig::default();
        let mut f = run(10_000, 1);
        f.lockstep = true;
        assert!(
            judge(&f, &t)
                .line
                .contains("1 misses in lockstep: the loop hung")
        );
        let mut f = run(10_000, 0);
        f.log = Some(LogFacts {
            missing_at_end: 7,
            ..Default::default()
        });
        assert_eq!(judge(&f, &t).grade, Grade::Invalid);
        let mut f = run(5_000, 0);
        f.expected = Some(10_000);
        assert!(
            judge(&f, &t)
                .line
                .contains("io published 5000 of the 10000 samples asked for")
        );
        let mut f = run(10_000, 0);
        f.published = None;
        assert_eq!(judge(&f, &t).grade, Grade::Invalid);
        assert!(
            VerdictConfig {
                miss_degraded: 0.5,
                miss_invalid: 0.1
            }
            .validate()
            .is_err()
        );
    }
}
