//! The controller's HTTP contract, shared by the controller (which serves it) and the
//! operator (which reads and drives it): the JSON `/status` document ([`status`]) the
//! handover calls ([`handover`]) and the hot-standby calls ([`standby`]). Serde is its one dependency.
//!
//! The schema only grows: fields are added (with serde defaults, so an older peer's
//! document still parses), never renamed or removed.

pub mod handover;
pub mod standby;
pub mod status;
