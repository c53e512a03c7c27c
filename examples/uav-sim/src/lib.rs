//! A simulated RotorS hummingbird for edge-mpc, in place of Gazebo: the UAV's side of
//! the control loop as a ROS1 node, with the reference trajectories and a flight report.
//!
//! - [`plant`]: the nonlinear quadrotor (the paper's model with yaw, thrust limits, motor
//!   lag, wind, a ground) integrated at 1 ms, and its odometry sensor.
//! - [`delay`]: network delay injection on both links (fixed, uniform, the paper's
//!   heavy-tailed Wi-Fi), delivered in order as TCP does.
//! - [`reference`]: the paper's circle, spiral and helix, a figure-eight, and the
//!   `MultiDOFJointTrajectory` window the controller reads.
//! - [`failsafe`]: the command-loss failsafe: level hover thrust when the commands stop.
//! - [`flight`]: the node: odometry out at 100 Hz, commands in, latency feedback out,
//!   reference out, and the recorder.
//! - [`recorder`] and [`report`]: the log, its summary and the pictures.

pub mod delay;
pub mod failsafe;
pub mod flight;
pub mod plant;
pub mod recorder;
pub mod reference;
pub mod report;
