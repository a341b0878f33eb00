//! The processes of a rig, each a library type under a thin main in `services/`.

pub mod control_loop;
pub mod designer;
pub mod io;
pub mod logger;
