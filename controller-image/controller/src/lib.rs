//! edge-mpc's controller service: a ROS1 node that closes the UAV's control loop at a
//! fixed rate and measures the three delays of the loop: uplink d1 (state stamp to
//! arrival), execution d2 (step start to publication) and downlink d3 (command stamp
//! to arrival at the UAV, from the UAV's latency feedback).
//!
//! Without the default `node` feature only the re-exported HTTP contract ([`status`],
//! [`handover`], from the `edge-mpc-api` crate) is built.

#![cfg_attr(not(feature = "node"), allow(unused))]

pub use edge_mpc_api::{handover, status};

#[cfg(feature = "node")]
pub mod app;
#[cfg(feature = "node")]
pub mod command;
#[cfg(feature = "node")]
pub mod control;
#[cfg(feature = "node")]
pub mod law;
#[cfg(feature = "node")]
pub mod peer;
#[cfg(feature = "node")]
pub mod resume;
pub mod standby;
#[cfg(feature = "node")]
pub mod telemetry;
