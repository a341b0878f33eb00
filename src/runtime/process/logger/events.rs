//! What the logger records besides samples: parameter sets as they are published, and changes
//! seen on status — the loop's active version, io's watchdog and link sessions, the
//! supervisor's restarts.
//! Pure: status in, event texts out.

use crate::ipc::{ParamsMsg, Status};

/// The event for a published parameter set.
pub fn params_event(m: &ParamsMsg) -> String {
    // the set as published (names and report included); a message without text, unpacked
    let text = m.text().map_or_else(
        || {
            m.to_params()
                .to_toml()
                .unwrap_or_else(|e| format!("# the set as received has no TOML form: {e}\n"))
        },
        str::to_string,
    );
    crate::log::param_events::published(m.version, m.activate_at_seq, &text)
}

/// The name of a box's `FAULT` code (`docs/crio-protocol.md` § 3.5).
fn fault_name(code: u64) -> &'static str {
    match code {
        1 => "watchdog: consecutive",
        2 => "watchdog: late fraction",
        3 => "e-stop",
        4 => "overrun",
        _ => "other",
    }
}

/// Remembers what status last said, to turn changes into events.
#[derive(Debug, Clone, Default)]
pub struct StatusEvents {
    loop_versions: Option<(u64, u64)>,
    watchdog: bool,
    sessions: u64,
    faults: u64,
    restarts: Option<u64>,
    gave_up: bool,
    /// Writes the bridge has refused (its count restarts with it).
    bridge_refused: u64,
}

impl StatusEvents {
    /// The event (seq, text) this status makes, if it changes something.
    pub fn on_status(&mut self, st: &Status) -> Option<(u64, String)> {
        match st.source {
            Status::LOOP => {
                let v = (st.active_version, st.rejected_version);
                if self.loop_versions == Some(v) || (self.loop_versions.is_none() && v == (0, 0)) {
                    self.loop_versions = Some(v);
                    return None;
                }
                self.loop_versions = Some(v);
                Some((
                    st.last_seq,
                    format!(
                        "loop: active parameter version {} ({})",
                        st.active_version,
                        st.message()
                    ),
                ))
            }
            Status::IO => {
                let mut said = Vec::new();
                let on = st.flags & Status::WATCHDOG != 0;
                if on != self.watchdog {
                    self.watchdog = on;
                    said.push(format!("io: watchdog {}", if on { "on" } else { "off" }));
                }
                let l = &st.link;
                if l.sessions > self.sessions.max(1) {
                    said.push(format!(
                        "io: cRIO link reconnected (session {}); {} samples skipped for outages, {} frames lost so far",
                        l.sessions, l.outage, l.lost
                    ));
                }
                self.sessions = self.sessions.max(l.sessions);
                if l.faults > self.faults {
                    said.push(format!(
                        "io: cRIO box fault code {} ({}) at sample {}; {} so far; START sent to clear it",
                        l.last_fault_code,
                        fault_name(l.last_fault_code),
                        l.last_fault_seq,
                        l.faults
                    ));
                    self.faults = l.faults;
                }
                (!said.is_empty()).then(|| (st.last_seq, said.join("; ")))
            }
            Status::SUPERVISOR => {
                let gave_up = st.flags & Status::GAVE_UP != 0;
                if gave_up && !std::mem::replace(&mut self.gave_up, true) {
                    return Some((st.last_seq, format!("up: {}", st.message())));
                }
                let before = self.restarts.replace(st.restarts);
                if before == Some(st.restarts) || (before.is_none() && st.restarts == 0) {
                    return None;
                }
                Some((
                    st.last_seq,
                    format!("up: {} restarts so far; {}", st.restarts, st.message()),
                ))
            }
            Status::BRIDGE => {
                let before = std::mem::replace(&mut self.bridge_refused, st.misses);
                (st.misses > before).then(|| {
                    (
                        st.last_seq,
                        format!(
                            "bridge: {} writes refused since it started; {}",
                            st.misses,
                            st.message()
                        ),
                    )
                })
            }
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn changes_become_events_once() {
        let mut e = StatusEvents::default();
        let mut lp = Status::new(Status::LOOP);
        assert_eq!(e.on_status(&lp), None, "open loop at start is no event");
        lp.active_version = 1;
        lp.last_seq = 42;
        assert_eq!(e.on_status(&lp).unwrap().0, 42);
        assert_eq!(e.on_status(&lp), None);
        let mut io = Status::new(Status::IO);
        io.flags = Status::WATCHDOG;
        assert_eq!(e.on_status(&io).unwrap().1, "io: watchdog on");
        io.flags = 0;
        assert_eq!(e.on_status(&io).unwrap().1, "io: watchdog off");
        io.link.sessions = 1;
        assert_eq!(e.on_status(&io), None, "the first session is no event");
        io.link.sessions = 2;
        io.link.outage = 1234;
        let (_, text) = e.on_status(&io).unwrap();
        assert!(
            text.contains("reconnected (session 2); 1234 samples"),
            "{text}"
        );
        assert_eq!(e.on_status(&io), None);
        (
            io.link.faults,
            io.link.last_fault_code,
            io.link.last_fault_seq,
        ) = (1, 1, 777);
        let (_, text) = e.on_status(&io).unwrap();
        assert!(
            text.contains("box fault code 1 (watchdog: consecutive) at sample 777; 1 so far"),
            "{text}"
        );
        assert_eq!(e.on_status(&io), None, "once per fault");
        let mut up = Status::new(Status::SUPERVISOR);
        assert_eq!(e.on_status(&up), None);
        up.restarts = 1;
        up.set_message("restarted modalrt-loop");
        assert_eq!(
            e.on_status(&up).unwrap().1,
            "up: 1 restarts so far; restarted modalrt-loop"
        );
        assert_eq!(e.on_status(&up), None);
        let mut br = Status::new(Status::BRIDGE);
        assert_eq!(e.on_status(&br), None);
        br.misses = 1;
        br.set_message("1 refused (last: unknown user 'eve')");
        let (_, text) = e.on_status(&br).unwrap();
        assert!(
            text.contains("1 writes refused") && text.contains("eve"),
            "{text}"
        );
        assert_eq!(e.on_status(&br), None, "once per refusal");
        br.misses = 0;
        assert_eq!(e.on_status(&br), None, "a restarted bridge counts from 0");
        br.misses = 1;
        assert!(e.on_status(&br).is_some(), "and its first refusal is one");
    }
}
