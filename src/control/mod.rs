//! The control side: the parameter-set contract between designer and loop ([`params`]) and the
//! real-time building blocks ([`biquad`]). Nothing here imports design code.

pub mod biquad;
pub mod params;

pub use biquad::Biquad;
pub use params::{ModalChannel, ParamError, ParamLimits, ParamSet};
