//! The UAV's command-loss failsafe, as real autopilots have (PX4's offboard-loss
//! failsafe, `COM_OF_LOSS_T`): when no `RollPitchYawrateThrust` command has been applied
//! for the timeout, the UAV's own autopilot takes over and holds a level attitude with
//! hover thrust (roll 0, pitch 0, yaw rate 0, thrust m g), until the next command
//! arrives, which hands control back at once.
//!
//! It engages only after the first command: before it the UAV rests on the ground with
//! its motors off. It holds the attitude only, not the position: the UAV coasts on with
//! the velocity it had, slowed by drag. That is what matters when the edge controller is
//! replaced (its pod restarts for a rollback): the UAV does not keep flying the last
//! tilted command for seconds.
//!
//! [`Failsafe`] is the rule, a pure function of (now, the last command and when it was
//! applied); [`CommandInput`] is the UAV's command input that applies it every plant
//! step and counts the engagements and the time engaged.

use crate::plant::{Command, PlantParams};

/// The failsafe's rule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Failsafe {
    /// Seconds without a command after which the failsafe engages; 0 (or less) disables it.
    pub timeout: f64,
    /// What the autopilot holds when engaged: level, no yaw rate, hover thrust.
    pub hover: Command,
}

impl Failsafe {
    /// The failsafe of a plant: hover thrust `mass * gravity`.
    pub fn new(timeout: f64, params: &PlantParams) -> Self {
        Self::with_hover_thrust(timeout, params.mass_kg * params.gravity)
    }

    /// The failsafe holding `thrust_n` (the plant's hover thrust, N).
    pub fn with_hover_thrust(timeout: f64, thrust_n: f64) -> Self {
        Self {
            timeout,
            hover: Command {
                roll: 0.0,
                pitch: 0.0,
                yaw_rate: 0.0,
                thrust_n,
            },
        }
    }

    /// Whether it is enabled.
    pub fn enabled(&self) -> bool {
        self.timeout > 0.0
    }

    /// Whether it is engaged at `now` when the last command was applied at `last_at`
    /// (`None`: no command yet). Times in seconds on one clock.
    pub fn engaged(&self, now: f64, last_at: Option<f64>) -> bool {
        self.enabled() && last_at.is_some_and(|t| now - t >= self.timeout)
    }

    /// The command the plant holds at `now`, and whether the failsafe is engaged, given
    /// the last command applied and when (`None`: none yet, so the motors are off).
    pub fn decide(&self, now: f64, last: Option<(f64, Command)>) -> (Command, bool) {
        match last {
            None => (Command::default(), false),
            Some((at, _)) if self.engaged(now, Some(at)) => (self.hover, true),
            Some((_, cmd)) => (cmd, false),
        }
    }
}

/// The UAV's command input: the last command applied, the failsafe over it, and how
/// often and how long the failsafe was engaged.
#[derive(Debug, Clone, PartialEq)]
pub struct CommandInput {
    pub failsafe: Failsafe,
    last: Option<(f64, Command)>,
    engaged: bool,
    engagements: u64,
    engaged_s: f64,
}

impl CommandInput {
    pub fn new(failsafe: Failsafe) -> Self {
        Self {
            failsafe,
            last: None,
            engaged: false,
            engagements: 0,
            engaged_s: 0.0,
        }
    }

    /// A command arrived (after its downlink delay) and is applied from `t` on.
    pub fn receive(&mut self, t: f64, cmd: Command) {
        self.last = Some((t, cmd));
    }

    /// The command the plant holds over the step of `dt` seconds that ends at `t`, and
    /// whether the failsafe is engaged; counts an engagement when it engages and the
    /// step's time while engaged.
    pub fn step(&mut self, t: f64, dt: f64) -> (Command, bool) {
        let (cmd, engaged) = self.failsafe.decide(t, self.last);
        if engaged {
            if !self.engaged {
                self.engagements += 1;
            }
            self.engaged_s += dt;
        }
        self.engaged = engaged;
        (cmd, engaged)
    }

    /// Whether a command has arrived (before the first the motors are off).
    pub fn received_any(&self) -> bool {
        self.last.is_some()
    }

    /// Whether the failsafe was engaged at the last step.
    pub fn engaged(&self) -> bool {
        self.engaged
    }

    /// How many times the failsafe engaged.
    pub fn engagements(&self) -> u64 {
        self.engagements
    }

    /// Total time engaged, s.
    pub fn engaged_s(&self) -> f64 {
        self.engaged_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{Plant, PlantState};

    fn tilted() -> Command {
        Command {
            roll: -0.2,
            pitch: 0.3,
            yaw_rate: 0.5,
            thrust_n: 8.0,
        }
    }

    #[test]
    fn failsafe_engages_after_the_timeout_and_not_before() {
        let params = PlantParams {
            mass_kg: 1.3,
            gravity: 9.8,
            ..PlantParams::default()
        };
        let f = Failsafe::new(0.5, &params);
        let last = Some((2.0, tilted()));
        // before the timeout: the last command, untouched
        for now in [2.0, 2.1, 2.25, 2.499] {
            assert_eq!(f.decide(now, last), (tilted(), false), "at {now}");
        }
        // from the timeout on: level, no yaw rate, hover thrust of this plant
        let hover = Command {
            roll: 0.0,
            pitch: 0.0,
            yaw_rate: 0.0,
            thrust_n: 1.3 * 9.8,
        };
        for now in [2.501, 3.0, 60.0] {
            assert_eq!(f.decide(now, last), (hover, true), "at {now}");
        }
    }

    #[test]
    fn failsafe_does_not_engage_before_the_first_command() {
        let f = Failsafe::new(0.5, &PlantParams::default());
        for now in [0.0, 0.6, 10.0, 1e6] {
            let (cmd, engaged) = f.decide(now, None);
            assert!(!engaged, "at {now}");
            assert_eq!(cmd, Command::default(), "motors off on the ground at {now}");
            assert!(!f.engaged(now, None));
        }
    }

    #[test]
    fn failsafe_is_disabled_by_a_zero_timeout() {
        for timeout in [0.0, -1.0] {
            let f = Failsafe::new(timeout, &PlantParams::default());
            assert!(!f.enabled());
            for now in [1.0, 1.6, 100.0] {
                assert_eq!(
                    f.decide(now, Some((1.0, tilted()))),
                    (tilted(), false),
                    "{timeout} at {now}"
                );
            }
        }
        assert!(Failsafe::new(0.5, &PlantParams::default()).enabled());
    }

    #[test]
    fn command_input_releases_on_a_new_command_and_counts_engagements() {
        let dt = 0.001;
        let mut input = CommandInput::new(Failsafe::new(0.5, &PlantParams::default()));
        let hover = input.failsafe.hover;
        let mut steps = 0u64;
        let mut run = |input: &mut CommandInput, seconds: f64, at_command: Option<Command>| {
            let mut out = Vec::new();
            for k in 0..(seconds / dt).round() as u64 {
                steps += 1;
                let t = steps as f64 * dt;
                if k == 0
                    && let Some(c) = at_command
                {
                    input.receive(t, c);
                }
                out.push(input.step(t, dt));
            }
            out
        };
        // on the ground for a while: never engaged
        let ground = run(&mut input, 2.0, None);
        assert!(ground.iter().all(|&(c, e)| c == Command::default() && !e));
        assert_eq!((input.engagements(), input.engaged_s()), (0, 0.0));
        // a command, then silence for 1.2 s: 0.5 s of the command, then 0.7 s of failsafe
        let out = run(&mut input, 1.2, Some(tilted()));
        let held = out.iter().take_while(|&&(c, e)| c == tilted() && !e).count();
        assert!((499..=501).contains(&held), "{held} steps of the command");
        assert!(out[held..].iter().all(|&(c, e)| c == hover && e));
        assert!(input.engaged());
        assert_eq!(input.engagements(), 1);
        assert!((input.engaged_s() - 0.7).abs() < 1.5e-3, "{}", input.engaged_s());
        // the next command hands control back at once, in the very step it arrives
        let back = Command {
            pitch: -0.1,
            thrust_n: 7.5,
            ..Command::default()
        };
        let out = run(&mut input, 0.3, Some(back));
        assert!(out.iter().all(|&(c, e)| c == back && !e), "{:?}", out[0]);
        assert!(!input.engaged());
        // silence again (1.3 s since that command): a second engagement of 0.8 s, the time adds up
        let out = run(&mut input, 1.0, None);
        assert!(out.last().is_some_and(|&(c, e)| c == hover && e));
        assert_eq!(input.engagements(), 2);
        assert!((input.engaged_s() - 1.5).abs() < 2.5e-3, "{}", input.engaged_s());
    }

    /// The UAV in steady tilted flight (the controller's last command before its pod went
    /// away: tilted, turning, the thrust that holds the altitude at that tilt, moving at
    /// 1 m/s), then no command for `seconds`: the state at the end, the state at 0.5 s,
    /// the horizontal acceleration over the last 0.1 s, and the failsafe's engagements.
    fn fly_after_a_tilted_command(timeout: f64, seconds: f64) -> (PlantState, PlantState, [f64; 2], u64) {
        let params = PlantParams::default();
        let dt = 0.001;
        let mut last = tilted();
        last.thrust_n = params.mass_kg * params.gravity / (last.roll.cos() * last.pitch.cos());
        let state = PlantState {
            position: [0.0, 0.0, 2.0],
            velocity: [1.0, 0.0, 0.0],
            rpy: [last.roll, last.pitch, 0.0],
            thrust_n: last.thrust_n,
        };
        let mut plant = Plant::new(params.clone(), state, Command::default());
        let mut input = CommandInput::new(Failsafe::new(timeout, &params));
        input.receive(0.0, last);
        let n = (seconds / dt).round() as u64;
        let (mut v_before, mut at_half) = ([0.0; 2], state);
        for k in 1..=n {
            let (cmd, _) = input.step(k as f64 * dt, dt);
            plant.command = cmd;
            plant.step(dt, [0.0; 3]);
            if k == n - 100 {
                v_before = [plant.state.velocity[0], plant.state.velocity[1]];
            }
            if k == 500 {
                at_half = plant.state;
            }
        }
        let v = plant.state.velocity;
        let acc = [(v[0] - v_before[0]) / 0.1, (v[1] - v_before[1]) / 0.1];
        (plant.state, at_half, acc, input.engagements())
    }

    #[test]
    fn failsafe_levels_the_uav_and_holds_its_altitude() {
        let norm = |a: [f64; 2]| a[0].hypot(a[1]);
        // holding the last command (failsafe disabled) for 4 s
        let (held, _, held_acc, n) = fly_after_a_tilted_command(0.0, 4.0);
        assert_eq!(n, 0);
        // the failsafe after 0.5 s
        let (safe, engaged_at, safe_acc, n) = fly_after_a_tilted_command(0.5, 4.0);
        assert_eq!(n, 1);
        // the held command keeps accelerating sideways at about g tan(tilt), at its altitude
        assert!(norm(held_acc) > 3.0, "held: {held_acc:?}");
        assert!((held.position[2] - 2.0).abs() < 1e-6, "held: {held:?}");
        // level: only the drag of the speed it has decelerates it
        let speed = safe.velocity[0].hypot(safe.velocity[1]);
        assert!(speed > 0.5, "it coasts on: {safe:?}");
        assert!(
            norm(safe_acc) < 0.11 * speed + 0.01 && norm(safe_acc) < 0.1 * norm(held_acc),
            "failsafe: {safe_acc:?} at {speed} m/s vs held {held_acc:?}"
        );
        assert!(safe.rpy[0].abs() < 1e-3 && safe.rpy[1].abs() < 1e-3, "{:?}", safe.rpy);
        // no yaw rate: the heading it had when the failsafe engaged (0.5 rad/s for 0.5 s)
        assert!((safe.rpy[2] - 0.25).abs() < 2e-3, "yaw {}", safe.rpy[2]);
        assert!((engaged_at.rpy[2] - safe.rpy[2]).abs() < 2e-3);
        // hover thrust: the altitude sags only by what the levelling costs (the tilted
        // thrust vector's lost lift while it levels), and drag stops the sinking
        let drift = safe.position[2] - engaged_at.position[2];
        assert!(drift.abs() < 0.25, "drift {drift} m");
        assert!(safe.velocity[2].abs() < 0.05, "vz {}", safe.velocity[2]);
        // and it goes much less far than the held command took it
        let away = |s: &PlantState, from: &PlantState| {
            (s.position[0] - from.position[0]).hypot(s.position[1] - from.position[1])
        };
        let (held_half, _, _, _) = fly_after_a_tilted_command(0.0, 0.5);
        assert!(away(&held, &held_half) > 1.5 * away(&safe, &engaged_at));
    }
}
