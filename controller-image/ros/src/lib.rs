//! A small ROS1 client: the master and slave XML-RPC APIs and TCPROS.
//!
//! Written in the repo because the crates tried do not meet the controller's needs
//! (see the README): it sets TCP_NODELAY on both ends of every connection, lets
//! the caller fill `header.seq`, re-registers after a master restart (and registers again
//! the peers it is connected to, which roscpp and rospy nodes never do), and resolves
//! host names without glibc's NSS, so the binary can be static.

pub mod http;
pub mod msgdef;
pub mod msgs;
pub mod net;
mod node;
pub mod peers;
pub mod tcpros;
pub mod wire;
pub mod xmlrpc;

pub use node::{DEFAULT_REFRESH_INTERVAL, LinkInfo, NodeOptions, Publisher, RosNode};
