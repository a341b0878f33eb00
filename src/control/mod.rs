//! The control side: the parameter-set contract between designer and loop ([`params`]) and the
//! real-time building blocks ([`biquad`]). Nothing here imports design code.

pub mod biquad;
pub mod kernel;
pub mod params;

pub use biquad::Biquad;
pub use kernel::{Kernel, Prepared};
pub use params::{ModalChannel, ParamError, ParamLimits, ParamSet};
