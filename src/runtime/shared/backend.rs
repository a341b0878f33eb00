//! The hardware interface (ros2_control's *hardware component*): what io drives and samples.
//!
//! A backend has a lifecycle — [`Backend::start`], then per sample a [`Backend::write`] of the
//! outputs and a [`Backend::read`] of the inputs, then [`Backend::stop`] — and every step can
//! fail. It either is **ticked** (io's clock, real time or lockstep, decides when a sample is
//! taken: the simulated beam; io writes the outputs answering the previous sample, then reads
//! this one) or **owns the tick** (the hardware's own timer clocks the rig, as the cRIO's FPGA
//! loop does): then io waits in [`Backend::poll_tick`] for the box's sample, reads it, and
//! writes the answer before the box's next tick. The backend is chosen by the rig config's
//! tagged [`BackendConfig`].

use crate::ipc::LinkCounters;
use crate::model::{BeamConfig, Simulator};
use crate::rig::{BackendConfig, Channels, RigConfig};

/// Who decides when a sample is taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Clocking {
    /// io's clock (real time or lockstep) ticks the backend.
    Ticked,
    /// The backend's hardware clocks the rig: io waits in [`Backend::poll_tick`].
    OwnsTick,
}

/// A sample the hardware clocked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BoxTick {
    /// Arrival at io, CLOCK_MONOTONIC [ns].
    pub at_ns: u64,
    /// The sample's seq (continuing across box sessions).
    pub seq: u64,
    /// The link's latencies this sample completes [ns], 0 where not measured.
    pub link: LinkTimes,
}

/// The latency legs of a hardware link ([`crate::crio::timing`]), 0 = not measured.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkTimes {
    /// The sample's way box → io.
    pub box_to_io: u64,
    /// The way io → box of the command the box applied at this sample's tick.
    pub io_to_box: u64,
    /// The box's own view: from a tick to the arrival of the command answering it.
    pub box_reply: u64,
}

/// Why a backend step failed.
#[derive(Debug, thiserror::Error)]
pub enum BackendError {
    /// The backend could not be built from the configuration.
    #[error("backend configuration: {0}")]
    Config(String),
    /// The channel counts do not match the rig configuration.
    #[error("the backend has {got:?} channels, the rig config says {want:?}")]
    Channels {
        /// The backend's.
        got: Channels,
        /// The rig's.
        want: Channels,
    },
    /// A step was called in the wrong lifecycle state.
    #[error("backend not started")]
    NotStarted,
    /// [`Backend::poll_tick`] on a backend that does not own the tick.
    #[error("this backend does not own the sample clock")]
    NotClocking,
    /// The hardware failed (link lost, fault latched, …).
    #[error("backend: {0}")]
    Hardware(String),
    /// The hardware is not what the rig describes (another channel layout, another rate): no
    /// sample may be exchanged with it, and trying again cannot help.
    #[error("backend refused: {0}")]
    Refused(String),
}

/// What reached the structure during a sample, as hardware that owns the tick reports it: the
/// outputs it applied (quantised as it quantised them) and the sample flags that say why they
/// differ from io's command ([`crate::ipc::Sample::MISS`], `WATCHDOG`, `BOX_*`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Applied {
    /// Actuator values applied (the first `actuators` are used).
    pub actuators: [f64; crate::ipc::MAX_CHANNELS],
    /// Stack drive applied.
    pub stack: f64,
    /// Sample flags to add.
    pub flags: u32,
}

/// One sample's worth of I/O with the rig.
pub trait Backend: Send {
    /// Actuator and sensor counts.
    fn channels(&self) -> Channels;
    /// Who clocks the rig.
    fn clocking(&self) -> Clocking {
        Clocking::Ticked
    }
    /// Brings the hardware to a state where samples flow (outputs at zero).
    fn start(&mut self) -> Result<(), BackendError>;
    /// For [`Clocking::OwnsTick`]: waits at most `timeout` for the box's next sample; returns
    /// its arrival (CLOCK_MONOTONIC [ns]) and its seq, which io publishes as the sample's seq
    /// (so a lost frame is a seq gap downstream).
    fn poll_tick(&mut self, timeout: std::time::Duration) -> Result<Option<BoxTick>, BackendError> {
        let _ = timeout;
        Err(BackendError::NotClocking)
    }
    /// Outputs from now on (a ticked backend applies them to the sample read next; a box
    /// applies them at its next tick). No allocation.
    fn write(&mut self, actuators: &[f64], stack: f64) -> Result<(), BackendError>;
    /// This sample's sensors into `sensors`; returns the accelerometer. No allocation.
    fn read(&mut self, sensors: &mut [f64]) -> Result<f64, BackendError>;
    /// Work that may wait until the sample is published (the simulator's state update).
    fn settle(&mut self) {}
    /// The counters of a hardware link (none for a backend without one).
    fn link(&self) -> Option<LinkCounters> {
        None
    }
    /// For [`Clocking::OwnsTick`]: what the hardware applied during the sample last returned
    /// by [`Backend::poll_tick`] (none: it applied exactly what io wrote). No allocation.
    fn applied(&self) -> Option<Applied> {
        None
    }
    /// Outputs to their safe state and the hardware released.
    fn stop(&mut self) -> Result<(), BackendError>;
}

/// The backend of a rig configuration (lockstep or real time), checked against the rig's
/// channel counts.
/// `stop` is looked at while a backend waits for its hardware (handshakes, reconnections).
pub fn open(
    cfg: &RigConfig,
    lockstep: bool,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> Result<Box<dyn Backend>, BackendError> {
    let b: Box<dyn Backend> = match &cfg.io.backend {
        BackendConfig::Sim => {
            let beam = cfg
                .beam_config()
                .map_err(|e| BackendError::Config(e.to_string()))?;
            Box::new(SimBackend::new(&beam)?)
        }
        BackendConfig::Crio { .. } => Box::new(super::crio_backend::CrioBackend::from_rig(
            cfg, lockstep, stop,
        )?),
    };
    if b.channels() != cfg.channels() {
        return Err(BackendError::Channels {
            got: b.channels(),
            want: cfg.channels(),
        });
    }
    Ok(b)
}

/// The beam model, stepped with an exact zero-order hold, ticked by io.
pub struct SimBackend {
    sim: Simulator,
    u: Vec<f64>,
    y: Vec<f64>,
    np: usize,
    started: bool,
}

impl SimBackend {
    /// The simulator of a beam configuration (its `[sim]` table included).
    pub fn new(cfg: &BeamConfig) -> Result<Self, BackendError> {
        let sim = Simulator::from_config(cfg).map_err(|e| BackendError::Config(e.to_string()))?;
        let np = cfg.patches.len();
        Ok(SimBackend {
            u: vec![0.0; sim.n_inputs()],
            y: vec![0.0; sim.n_outputs()],
            sim,
            np,
            started: false,
        })
    }
}

impl Backend for SimBackend {
    fn channels(&self) -> Channels {
        Channels {
            actuators: self.np,
            sensors: self.np,
        }
    }

    fn start(&mut self) -> Result<(), BackendError> {
        self.started = true;
        Ok(())
    }

    #[inline]
    fn write(&mut self, actuators: &[f64], stack: f64) -> Result<(), BackendError> {
        if !self.started {
            return Err(BackendError::NotStarted);
        }
        self.u[..self.np].copy_from_slice(&actuators[..self.np]);
        self.u[self.np] = stack;
        Ok(())
    }

    #[inline]
    fn read(&mut self, sensors: &mut [f64]) -> Result<f64, BackendError> {
        if !self.started {
            return Err(BackendError::NotStarted);
        }
        self.sim.measure(&self.u, &mut self.y);
        sensors[..self.np].copy_from_slice(&self.y[..self.np]);
        Ok(self.y[self.np])
    }

    #[inline]
    fn settle(&mut self) {
        self.sim.advance();
    }

    fn stop(&mut self) -> Result<(), BackendError> {
        self.started = false;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::config::DEFAULT_BEAM_TOML;

    #[test]
    fn the_sim_backend_follows_its_lifecycle() {
        let quiet = DEFAULT_BEAM_TOML
            .replace("sensor_noise_std = 0.0005", "sensor_noise_std = 0.0")
            .replace("acc_noise_std = 0.0005", "acc_noise_std = 0.0")
            .replace("adc_bits = 16", "adc_bits = 0");
        let beam = BeamConfig::from_toml_str(&quiet, "beam").unwrap();
        let mut b = SimBackend::new(&beam).unwrap();
        assert_eq!(b.clocking(), Clocking::Ticked);
        assert!(matches!(
            b.poll_tick(std::time::Duration::ZERO),
            Err(BackendError::NotClocking)
        ));
        let mut y = [0.0; 4];
        assert!(matches!(
            b.write(&[0.0; 4], 0.0),
            Err(BackendError::NotStarted)
        ));
        assert!(matches!(b.read(&mut y), Err(BackendError::NotStarted)));
        b.start().unwrap();
        // the state moves only in settle(): a step on the stack shows after it
        b.write(&[0.0; 4], 1.0).unwrap();
        let a0 = b.read(&mut y).unwrap();
        assert_eq!(
            b.read(&mut y).unwrap(),
            a0,
            "reading twice reads the same sample"
        );
        b.settle();
        let a1 = b.read(&mut y).unwrap();
        assert!(a1 != a0 && a1.is_finite());
        b.stop().unwrap();
        assert!(b.read(&mut y).is_err());
    }
}
