//! The hardware interface: what io drives and samples. The simulated beam today; the cRIO link
//! implements the same trait.

use modalrt::model::{BeamConfig, Simulator};

/// One sample's worth of I/O with the rig.
pub trait Backend {
    /// Piezo sensors.
    fn n_sensors(&self) -> usize;
    /// Piezo actuators.
    fn n_actuators(&self) -> usize;
    /// Applies `actuators` and `stack` from now on and returns this sample's sensors (written
    /// into `sensors`) and accelerometer.
    fn exchange(&mut self, actuators: &[f64], stack: f64, sensors: &mut [f64]) -> f64;

    /// Work that may wait until the sample is published (the simulator's state update).
    fn settle(&mut self) {}
}

/// The beam model, stepped with an exact zero-order hold.
pub struct SimBackend {
    sim: Simulator,
    u: Vec<f64>,
    y: Vec<f64>,
    np: usize,
}

impl SimBackend {
    /// The simulator of a beam configuration (its `[sim]` table included).
    pub fn new(cfg: &BeamConfig) -> Result<Self, String> {
        let sim = Simulator::from_config(cfg).map_err(|e| e.to_string())?;
        let np = cfg.patches.len();
        Ok(SimBackend {
            u: vec![0.0; sim.n_inputs()],
            y: vec![0.0; sim.n_outputs()],
            sim,
            np,
        })
    }
}

impl Backend for SimBackend {
    fn n_sensors(&self) -> usize {
        self.np
    }

    fn n_actuators(&self) -> usize {
        self.np
    }

    #[inline]
    fn exchange(&mut self, actuators: &[f64], stack: f64, sensors: &mut [f64]) -> f64 {
        self.u[..self.np].copy_from_slice(&actuators[..self.np]);
        self.u[self.np] = stack;
        self.sim.measure(&self.u, &mut self.y);
        sensors[..self.np].copy_from_slice(&self.y[..self.np]);
        self.y[self.np]
    }

    #[inline]
    fn settle(&mut self) {
        self.sim.advance();
    }
}
