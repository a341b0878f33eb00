//! Physical model of the rig: a clamped aluminium cantilever with collocated piezo patch pairs,
//! a piezo stack near the root (disturbance) and an accelerometer at the tip.
//!
//! The chain is [`BeamConfig`] (TOML) → [`mesh`] (nodes on every patch edge) → [`fem`]
//! (Hermite cubic elements, consistent mass) → [`eigen`] (mass-normalised modes) →
//! [`piezo`] (input and output shape vectors) → [`ModalModel`] (modal state space, exact
//! G(jω)) → [`Simulator`] (exact zero-order-hold discretisation, noise, ADC, delay).

pub mod config;
pub mod eigen;
pub mod fem;
pub mod mesh;
pub mod modal;
pub mod piezo;
pub mod sim;

pub use config::{BeamConfig, ConfigError};
pub use modal::{ModalModel, ModelError};
pub use sim::{SimConfig, Simulator};
