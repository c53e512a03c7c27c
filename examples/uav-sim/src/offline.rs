//! A flight without ROS and without real time: a control law (the MPC of edge-mpc, or
//! the controller's PD law) closes the loop on a plant, stepped in plant time, through
//! the controller's own conversions (RotorS odometry to the MPC's state, the MPC's input
//! to a `RollPitchYawrateThrust` command holding the yaw at 0).
//!
//! No network: every control period the odometry reaches the law at once and its command
//! acts from the next plant step on. The log is the one a real flight writes (samples
//! after each odometry tick, with the command held over the step before), so the summary,
//! the report and [`crate::identify`] read it alike.

use edge_mpc_controller::control::{command, odometry_to_state};
use edge_mpc_controller::law::ControlLaw;
use edge_mpc_ros::msgs::{Header, Odometry};
use mpc::sim::Rng;
use mpc::trajectory::{Trajectory, horizon_reference};

use crate::commands::CommandArrival;
use crate::plant::Command;
use crate::recorder::{Extras, FlightLog, FlightMeta, Sample};
use crate::uav::{PlantConfig, Uav};

/// What an offline flight flies.
#[derive(Debug, Clone, PartialEq)]
pub struct OfflineFlight {
    pub plant: PlantConfig,
    /// Flight time, s.
    pub duration: f64,
    /// Errors count from this flight time on, s.
    pub takeoff: f64,
    /// Tracking tolerance per axis, m.
    pub tolerance: f64,
    /// Plant integration step, s.
    pub plant_step: f64,
    /// Odometry and control rate, Hz.
    pub rate_hz: f64,
    /// The mass the controller assumes (its `spec.uav.massKg`), kg.
    pub controller_mass_kg: f64,
    /// Seed of the odometry noise.
    pub seed: u64,
}

impl Default for OfflineFlight {
    fn default() -> Self {
        Self {
            plant: PlantConfig::default(),
            duration: 30.0,
            takeoff: 5.0,
            tolerance: 0.4,
            plant_step: 0.001,
            rate_hz: 100.0,
            controller_mass_kg: 0.716,
            seed: 1,
        }
    }
}

/// Flies `trajectory` (named `name` in the log) with `law` in the loop.
pub fn fly_offline(
    cfg: &OfflineFlight,
    trajectory: &dyn Trajectory,
    name: &str,
    law: &mut dyn ControlLaw,
) -> anyhow::Result<FlightLog> {
    anyhow::ensure!(
        cfg.plant_step > 0.0 && cfg.rate_hz > 0.0 && cfg.plant_step <= 1.0 / cfg.rate_hz,
        "need 0 < plant step <= control period"
    );
    let dt = cfg.plant_step;
    let per_tick = (1.0 / (cfg.rate_hz * dt)).round().max(1.0) as u64;
    let ticks = (cfg.duration / dt).round() as u64;
    let first = trajectory.state_at(0.0);
    let mut uav = Uav::on_ground(&cfg.plant, first[0], first[1])?;
    let mut rng = Rng::new(cfg.seed.wrapping_mul(3).wrapping_add(1));
    let mut reference = Vec::with_capacity(law.horizon() + 1);
    let mut log = FlightLog::default();
    let mut seq = 0u32;
    for tick in 0..=ticks {
        let t = tick as f64 * dt;
        if tick % per_tick == 0 {
            let truth = uav.truth();
            let r = trajectory.state_at(t);
            let held = uav.command();
            if tick > 0 {
                log.samples.push(Sample {
                    t,
                    reference: [r[0], r[1], r[2], r[3], r[4], r[5]],
                    position: truth.position,
                    velocity: truth.velocity,
                    rpy: truth.rpy,
                    command: [held.thrust_n, held.roll, held.pitch, held.yaw_rate],
                    uplink_hold: 0.0,
                    failsafe: false,
                });
            }
            if tick == ticks {
                break;
            }
            let m = uav.odometry(&cfg.plant, &mut rng);
            let odom = Odometry {
                header: Header::default(),
                position: m.position,
                orientation: m.orientation,
                linear: m.linear_body,
                angular: m.angular_body,
                ..Odometry::default()
            };
            let state = odometry_to_state(&odom);
            horizon_reference(trajectory, t, law.step_seconds(), law.horizon(), &mut reference);
            let out = law
                .step(&state.x, &reference)
                .map_err(|e| anyhow::anyhow!("{} at {t:.2} s: {e}", law.name()))?;
            let c = command(&out.input, state.yaw, 0.0, cfg.controller_mass_kg);
            uav.set_command(Some(Command {
                roll: c.roll,
                pitch: c.pitch,
                yaw_rate: c.yaw_rate,
                thrust_n: c.thrust[2],
            }));
            log.commands.push(CommandArrival { t, seq, stamp_s: t });
            seq = seq.wrapping_add(1);
        }
        uav.step(dt, [0.0; 3]);
    }
    log.extras = Extras {
        meta: FlightMeta {
            trajectory: name.into(),
            duration_s: cfg.duration,
            takeoff_s: cfg.takeoff,
            tolerance_m: cfg.tolerance,
            uplink_delay: "none (offline)".into(),
            downlink_delay: "none (offline)".into(),
            controller: format!("{} (offline)", law.name()),
            noise: cfg.plant.noise_description(),
            odometry_sent: log.commands.len() as u64,
            commands_received: log.commands.len() as u64,
            command_period_s: 1.0 / cfg.rate_hz,
            plant: cfg.plant.kind.name().into(),
            mass_kg: cfg.plant.mass_kg(),
            ..FlightMeta::default()
        },
        ..Extras::default()
    };
    Ok(log)
}
