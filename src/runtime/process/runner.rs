//! The one runner of every process's life, in the manner of copper-rs's task runner and
//! ros2_control's lifecycle: it starts the side thread (status, parameter sets), applies the
//! RT settings to the calling thread (without SCHED_FIFO in lockstep, which keeps no clock and
//! polls), calls the task's [`Task::start`], its [`Task::step`] until it is done or the stop
//! flag is up, its [`Task::stop`] whatever happened, tells the side thread it is done, joins
//! it, and lets the task [`Task::finish`] into its report, which it logs as the run's summary.
//! A process's `run` is then what is its own: its ports and its cycle.

use crate::rt::RtSettings;
use crate::runtime::shared::service::Service;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

/// What a step says of the run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// Step again.
    Continue,
    /// The run is over (its budget spent, its input ended, its last step after the stop
    /// flag taken).
    Done,
}

/// A process's work.
pub trait Task {
    /// What its run did, logged as its summary.
    type Report: std::fmt::Display;
    /// Why it stopped with an error.
    type Error;

    /// Before the first step (the backend's activation, the clock's anchor).
    fn start(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }

    /// One cycle. `stopping`: SIGINT/SIGTERM arrived — the last step (a task with something to
    /// flush does it now); the runner stops after it whatever the step says.
    fn step(&mut self, stopping: bool) -> Result<Flow, Self::Error>;

    /// After the last step, whatever its result (the backend's deactivation).
    fn stop(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }

    /// After the side thread has ended: the report (and the files written on exit).
    fn finish(&mut self) -> Result<Self::Report, Self::Error>;
}

/// The thread beside the cycle (status, parameter sets): it runs until the runner sets the
/// `done` flag it is given, after the last step.
pub struct Side {
    done: Arc<AtomicBool>,
    handle: JoinHandle<()>,
}

impl Side {
    /// Starts `work` on a thread called `name`; `work` returns once `done` is set.
    pub fn spawn(
        name: &str,
        work: impl FnOnce(Arc<AtomicBool>) + Send + 'static,
    ) -> std::io::Result<Side> {
        let done = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&done);
        let handle = std::thread::Builder::new()
            .name(name.into())
            .spawn(move || work(flag))?;
        Ok(Side { done, handle })
    }

    fn end(self) {
        self.done.store(true, Ordering::Relaxed);
        if self.handle.join().is_err() {
            tracing::error!("the side thread panicked");
        }
    }
}

/// How the calling thread runs its cycle.
pub struct Plan<'a> {
    /// The process.
    pub svc: &'a Service,
    /// RT settings for the cycle's thread (none: a process off every RT path).
    pub rt: Option<RtSettings>,
    /// Lockstep: the settings without their SCHED_FIFO priority.
    pub lockstep: bool,
    /// The side thread, already started.
    pub side: Option<Side>,
}

/// Runs `task` to its end as the module says; the first error of its steps, its stop and its
/// finish is the result.
pub fn run<T: Task>(plan: Plan<'_>, task: &mut T) -> Result<T::Report, T::Error> {
    if let Some(rt) = &plan.rt {
        plan.svc.apply_rt(&if plan.lockstep {
            rt.without_priority()
        } else {
            rt.clone()
        });
    }
    let report = run_until(&plan.svc.stop, task, plan.side);
    if let Ok(r) = &report {
        tracing::info!("{r}");
    }
    report
}

/// The life of `task` without a [`Service`] (a client beside a remote rig): start, steps until
/// done or `stop`, stop, the side thread ended, finish — the first error is the result.
pub fn run_until<T: Task>(
    stop: &AtomicBool,
    task: &mut T,
    side: Option<Side>,
) -> Result<T::Report, T::Error> {
    let ran = task.start().and_then(|()| {
        loop {
            let stopping = stop.load(Ordering::Relaxed);
            match task.step(stopping) {
                Ok(Flow::Continue) if !stopping => {}
                Ok(_) => break Ok(()),
                Err(e) => break Err(e),
            }
        }
    });
    let stopped = task.stop();
    if let Some(side) = side {
        side.end();
    }
    let report = task.finish();
    ran.and(stopped).and(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Counts its life: steps until `budget`, then done.
    #[derive(Default)]
    struct Counter {
        budget: u32,
        steps: u32,
        started: bool,
        stopped: bool,
        fail_at: Option<u32>,
    }

    impl Task for Counter {
        type Report = String;
        type Error = String;
        fn start(&mut self) -> Result<(), String> {
            self.started = true;
            Ok(())
        }
        fn step(&mut self, _stopping: bool) -> Result<Flow, String> {
            self.steps += 1;
            if Some(self.steps) == self.fail_at {
                return Err(format!("failed at {}", self.steps));
            }
            Ok(if self.steps >= self.budget {
                Flow::Done
            } else {
                Flow::Continue
            })
        }
        fn stop(&mut self) -> Result<(), String> {
            self.stopped = true;
            Ok(())
        }
        fn finish(&mut self) -> Result<String, String> {
            Ok(format!("{} steps", self.steps))
        }
    }

    fn service(rig: &str) -> Service {
        let cfg = crate::rig::RigConfig::from_toml_str(
            crate::runtime::tools::demo::SIM_TOML,
            "sim.toml",
            std::path::Path::new("configs"),
        )
        .expect("the built-in rig")
        .with_rig(rig);
        Service::with_config("modalrt-runner-test", cfg).expect("a node")
    }

    /// A plan without RT settings.
    fn plan(svc: &Service, side: Option<Side>) -> Plan<'_> {
        Plan {
            svc,
            rt: None,
            lockstep: false,
            side,
        }
    }

    #[test]
    fn steps_to_done_stops_joins_the_side_thread_and_reports() {
        let svc = service("runner_done");
        let seen = Arc::new(AtomicBool::new(false));
        let s = Arc::clone(&seen);
        let side = Side::spawn("t-side", move |done| {
            while !done.load(Ordering::Relaxed) {
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
            s.store(true, Ordering::Relaxed);
        })
        .unwrap();
        let mut c = Counter {
            budget: 5,
            ..Counter::default()
        };
        assert_eq!(
            run(plan(&svc, Some(side)), &mut c),
            Ok("5 steps".to_string())
        );
        assert!(c.started && c.stopped && seen.load(Ordering::Relaxed));
    }

    #[test]
    fn an_error_still_stops_and_is_the_result() {
        let svc = service("runner_error");
        let mut c = Counter {
            budget: 100,
            fail_at: Some(3),
            ..Counter::default()
        };
        assert_eq!(
            run(plan(&svc, None), &mut c),
            Err("failed at 3".to_string())
        );
        assert!(c.stopped);
        assert_eq!(c.steps, 3);
    }

    #[test]
    fn the_stop_flag_ends_after_one_last_step() {
        let svc = service("runner_stop");
        svc.stop.store(true, Ordering::Relaxed);
        let mut c = Counter {
            budget: 1000,
            ..Counter::default()
        };
        assert_eq!(run(plan(&svc, None), &mut c), Ok("1 steps".to_string()));
    }
}
