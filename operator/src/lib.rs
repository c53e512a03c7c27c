//! edge-mpc operator: reconciles `MpcController` resources into a ROS master pod and an
//! MPC pod with host networking.
//!
//! The desired children are computed by pure functions in [`desired`] and the status by
//! [`status`]; [`reconcile`] is the only module that talks to the API server.

pub mod crd;
pub mod desired;
pub mod http;
pub mod metrics;
pub mod reconcile;
pub mod status;
