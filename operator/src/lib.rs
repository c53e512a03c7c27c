//! edge-mpc operator: reconciles `MpcController` resources into a ROS master pod and an
//! MPC pod with host networking.
//!
//! The desired children are computed by pure functions in [`desired`] and the status by
//! [`status`]; the revision history is [`revisions`], the SLO evaluation [`slo`] and the
//! rollout and rollback decisions [`rollout`], all pure. [`reconcile`] is the only module
//! that talks to the API server, [`probe`] the one that reads the controller's status.

pub mod crd;
pub mod desired;
pub mod freshness;
pub mod http;
pub mod manual;
pub mod metrics;
pub mod names;
pub mod plan;
pub mod pods;
pub mod policy;
pub mod probe;
pub mod reconcile;
pub mod revisions;
pub mod rollout;
pub mod slo;
pub mod standby;
pub mod status;
pub mod validation;
