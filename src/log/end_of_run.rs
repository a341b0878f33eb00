//! The end-of-run record: the event `modalrt up` appends to a log when a run ends, saying
//! what io published, so that a reader can tell a complete log from one whose tail is missing
//! (a logger killed or starved at the end) and a run that did not end cleanly (no record).
//! Read back by `log verify` and the Python reader (`python/modalrt/log.py`).

/// The first words of the record.
pub const PREFIX: &str = "end of run: ";

/// What io said of its run when it ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct EndOfRun {
    /// Samples io published.
    pub io_published: u64,
    /// The last seq io published (none: it published nothing).
    pub io_last_seq: Option<u64>,
}

/// The record's text for `end` (none: io did not say — killed, or it failed before it could).
pub fn text(end: Option<&EndOfRun>) -> String {
    match end {
        Some(EndOfRun {
            io_published,
            io_last_seq: Some(s),
        }) => format!("{PREFIX}io published {io_published} samples, the last seq {s}"),
        Some(_) => format!("{PREFIX}io published 0 samples"),
        None => format!("{PREFIX}io did not report its last sample (it was killed or failed)"),
    }
}

/// The record in `event`, if it is one: `Some(None)` for a run whose io did not report.
pub fn parse(event: &str) -> Option<Option<EndOfRun>> {
    let rest = event.strip_prefix(PREFIX)?;
    if rest.starts_with("io did not report") {
        return Some(None);
    }
    if rest == "io published 0 samples" {
        return Some(Some(EndOfRun {
            io_published: 0,
            io_last_seq: None,
        }));
    }
    let (n, s) = rest
        .strip_prefix("io published ")?
        .split_once(" samples, the last seq ")?;
    Some(Some(EndOfRun {
        io_published: n.parse().ok()?,
        io_last_seq: Some(s.parse().ok()?),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_form_round_trips_and_nothing_else_parses() {
        for e in [
            Some(EndOfRun {
                io_published: 300_000,
                io_last_seq: Some(300_123),
            }),
            Some(EndOfRun {
                io_published: 0,
                io_last_seq: None,
            }),
            None,
        ] {
            assert_eq!(parse(&text(e.as_ref())), Some(e));
        }
        assert_eq!(parse("io: watchdog on"), None);
        assert_eq!(
            parse("end of run: io published x samples, the last seq 1"),
            None
        );
    }
}
