//! The designer process (issue 11), as a library type. So far: its [`state`] directory, which
//! lets a designer killed at any moment be restarted and go on.

pub mod state;
