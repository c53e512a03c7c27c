//! A simulated RotorS hummingbird for edge-mpc, in place of Gazebo: the UAV's side of
//! the control loop as a ROS1 node, with the reference trajectories and a flight report.
//!
//! - [`plant`]: the nonlinear quadrotor (the paper's model with yaw, thrust limits, motor
//!   lag, wind, a ground) integrated at 1 ms, and its odometry sensor.
//! - [`rotors`]: the RotorS hummingbird: rigid body, four rotors with motor lag, rotor
//!   drag and RotorS' attitude controller, and its odometry sensor.
//! - [`uav`]: the choice between the two plants (`--plant paper-model|rotors`).
//! - [`delay`]: network delay injection on both links (fixed, uniform, the paper's
//!   heavy-tailed Wi-Fi), delivered in order as TCP does.
//! - [`reference`]: the paper's circle, spiral and helix, a figure-eight, and the
//!   `MultiDOFJointTrajectory` window the controller reads.
//! - [`failsafe`]: the command-loss failsafe: level hover thrust when the commands stop.
//! - [`flight`]: the node: odometry out at 100 Hz, commands in, latency feedback out,
//!   reference out, and the recorder.
//! - [`fleet`]: many UAVs in one process, each with its own master and controller, and
//!   the fleet's summary.
//! - [`scale`]: the fleet benchmark's points, table and curve (`make scale`).
//! - [`commands`]: every command's arrival on the UAV, and the gaps, doubled arrivals and
//!   `header.seq` anomalies in a window of the flight (handovers between controllers).
//! - [`recorder`] and [`report`]: the log, its summary and the pictures.
//! - [`offline`]: a flight without ROS or real time, the MPC in the loop in plant time.
//! - [`identify`]: the MPC's model fitted to a flight log, as a `spec.mpc.model` block.

pub mod commands;
pub mod delay;
pub mod failsafe;
pub mod fleet;
pub mod flight;
pub mod identify;
pub mod offline;
pub mod plant;
pub mod recorder;
pub mod reference;
pub mod report;
pub mod rotors;
pub mod scale;
pub mod uav;
