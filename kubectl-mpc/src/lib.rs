//! `kubectl mpc`: one screen for an MpcController, and the operations people reach for
//! (history, undo, retry, promote, abort, pause, resume). The screens are pure functions
//! of the objects ([`view`], [`history`], [`render`]); `main.rs` reads and writes them.

pub mod history;
pub mod render;
pub mod view;
