//! The plant a flight simulates, chosen on the command line (`--plant`): the paper's
//! model ([`crate::plant`], the MPC's own prediction model with yaw, a thrust limit and a
//! ground) or the RotorS hummingbird ([`crate::rotors`]). Both take the same
//! `RollPitchYawrateThrust` command and give the same odometry message, so the flight,
//! the recorder and the report do not know which one flies.

use mpc::sim::Rng;

use crate::plant::{Command, Measurement, Plant, PlantParams, PlantState, SensorNoise, measure, quaternion};
use crate::rotors::{RotorsNoise, RotorsParams, RotorsPlant, RotorsState, rotors_odometry};

/// Which plant flies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum PlantKind {
    /// The paper's model: first-order roll and pitch, linear drag, yaw, thrust limit, ground.
    PaperModel,
    /// The RotorS hummingbird: rigid body, four rotors with motor lag, rotor drag, and
    /// RotorS' attitude controller. The default: the plant the paper flew.
    #[default]
    Rotors,
}

impl PlantKind {
    /// The name on the command line and in the flight log.
    pub fn name(self) -> &'static str {
        match self {
            PlantKind::PaperModel => "paper-model",
            PlantKind::Rotors => "rotors",
        }
    }
}

/// What each plant is made of, and its odometry noise.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PlantConfig {
    pub kind: PlantKind,
    /// The paper model's parameters.
    pub paper: PlantParams,
    /// The RotorS hummingbird's figures.
    pub rotors: RotorsParams,
    /// Noise on the paper model's odometry (on its Euler angles).
    pub noise: SensorNoise,
    /// RotorS' odometry noise, on either plant's odometry when set.
    pub rotors_noise: Option<RotorsNoise>,
}

impl PlantConfig {
    /// Total mass of the plant that flies, kg.
    pub fn mass_kg(&self) -> f64 {
        match self.kind {
            PlantKind::PaperModel => self.paper.mass_kg,
            PlantKind::Rotors => self.rotors.mass_kg(),
        }
    }

    /// The odometry noise, for the flight log.
    pub fn noise_description(&self) -> String {
        match &self.rotors_noise {
            Some(n) => format!(
                "RotorS: position {} m, orientation {} (quaternion vector part), linear velocity {} m/s, angular velocity {} rad/s",
                n.position, n.orientation, n.linear_velocity, n.angular_velocity
            ),
            None => format!(
                "position {} m, velocity {} m/s, attitude {} rad",
                self.noise.position, self.noise.velocity, self.noise.attitude
            ),
        }
    }

    /// The thrust that holds it in a hover, N.
    pub fn hover_thrust(&self) -> f64 {
        match self.kind {
            PlantKind::PaperModel => self.paper.mass_kg * self.paper.gravity,
            PlantKind::Rotors => self.rotors.mass_kg() * self.rotors.gravity,
        }
    }
}

/// The true state the recorder writes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth {
    /// World frame, m.
    pub position: [f64; 3],
    /// World frame, m/s.
    pub velocity: [f64; 3],
    /// Roll, pitch, yaw (ZYX), rad.
    pub rpy: [f64; 3],
}

/// The simulated UAV.
#[derive(Debug, Clone)]
pub enum Uav {
    PaperModel(Plant),
    Rotors(Box<RotorsPlant>),
}

impl Uav {
    /// Resting on the ground at `(x, y)`, motors off.
    pub fn on_ground(config: &PlantConfig, x: f64, y: f64) -> anyhow::Result<Self> {
        Ok(match config.kind {
            PlantKind::PaperModel => Uav::PaperModel(Plant::new(
                config.paper.clone(),
                PlantState::on_ground(x, y),
                Command::default(),
            )),
            PlantKind::Rotors => Uav::Rotors(Box::new(RotorsPlant::new(
                config.rotors.clone(),
                RotorsState::on_ground(x, y),
            )?)),
        })
    }

    /// Holds `command` from now on; `None`: no command has arrived yet (motors off).
    pub fn set_command(&mut self, command: Option<Command>) {
        match self {
            Uav::PaperModel(p) => p.command = command.unwrap_or_default(),
            Uav::Rotors(p) => p.command = command,
        }
    }

    /// The command held now (zero before the first).
    pub fn command(&self) -> Command {
        match self {
            Uav::PaperModel(p) => p.command,
            Uav::Rotors(p) => p.command.unwrap_or_default(),
        }
    }

    /// Advances by `dt` seconds in `wind` (world frame, m/s).
    pub fn step(&mut self, dt: f64, wind: [f64; 3]) {
        match self {
            Uav::PaperModel(p) => p.step(dt, wind),
            Uav::Rotors(p) => p.step(dt, wind),
        }
    }

    /// The true state.
    pub fn truth(&self) -> Truth {
        match self {
            Uav::PaperModel(p) => Truth {
                position: p.state.position,
                velocity: p.state.velocity,
                rpy: p.state.rpy,
            },
            Uav::Rotors(p) => Truth {
                position: p.state.position,
                velocity: p.state.velocity,
                rpy: p.state.rpy(),
            },
        }
    }

    /// The odometry sensor's message.
    pub fn odometry(&self, config: &PlantConfig, rng: &mut Rng) -> Measurement {
        match (self, &config.rotors_noise) {
            (Uav::PaperModel(p), None) => measure(p, &config.noise, rng),
            (Uav::PaperModel(p), Some(n)) => {
                let exact = measure(p, &SensorNoise::default(), rng);
                rotors_odometry(
                    p.state.position,
                    quaternion(p.state.rpy),
                    p.state.velocity,
                    exact.angular_body,
                    Some(n),
                    rng,
                )
            }
            (Uav::Rotors(p), n) => p.odometry(n.as_ref(), rng),
        }
    }
}
