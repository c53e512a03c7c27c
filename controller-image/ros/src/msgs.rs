//! The messages the controller exchanges, with their ROS1 serialisation.
//!
//! Definitions live in `msg/` (copies of the ROS ones, plus mav_msgs and our
//! `edge_mpc_msgs/CommandLatency`); MD5 sums are computed from them by
//! [`crate::ros::msgdef`].

use crate::wire::{DecodeError, Reader, Time, Writer};

/// A message type that can go over TCPROS.
pub trait RosMessage: Sized + Send + 'static {
    /// Full ROS type name, such as `nav_msgs/Odometry`.
    const TYPE: &'static str;
    /// Serialises the message body.
    fn encode(&self, w: &mut Writer);
    /// Reads the message body.
    fn decode(r: &mut Reader<'_>) -> Result<Self, DecodeError>;
    /// Whether every floating-point field is finite.
    fn is_finite(&self) -> bool;

    /// Serialises to a fresh buffer.
    fn to_bytes(&self) -> Vec<u8> {
        let mut w = Writer::default();
        self.encode(&mut w);
        w.buf
    }

    /// Decodes a whole message, refusing leftover bytes.
    fn from_bytes(bytes: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::new(bytes);
        let m = Self::decode(&mut r)?;
        r.finish()?;
        Ok(m)
    }
}

fn finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// `std_msgs/Header`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Header {
    pub seq: u32,
    pub stamp: Time,
    pub frame_id: String,
}

impl Header {
    fn encode(&self, w: &mut Writer) {
        w.u32(self.seq);
        w.time(self.stamp);
        w.string(&self.frame_id);
    }
    fn decode(r: &mut Reader<'_>) -> Result<Self, DecodeError> {
        Ok(Self {
            seq: r.u32()?,
            stamp: r.time()?,
            frame_id: r.string()?,
        })
    }
}

/// `nav_msgs/Odometry`. Quaternions are `[x, y, z, w]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Odometry {
    pub header: Header,
    pub child_frame_id: String,
    pub position: [f64; 3],
    pub orientation: [f64; 4],
    pub pose_covariance: [f64; 36],
    /// Linear velocity in the child (body) frame, as RotorS publishes it.
    pub linear: [f64; 3],
    pub angular: [f64; 3],
    pub twist_covariance: [f64; 36],
}

impl Default for Odometry {
    fn default() -> Self {
        Self {
            header: Header::default(),
            child_frame_id: String::new(),
            position: [0.0; 3],
            orientation: [0.0, 0.0, 0.0, 1.0],
            pose_covariance: [0.0; 36],
            linear: [0.0; 3],
            angular: [0.0; 3],
            twist_covariance: [0.0; 36],
        }
    }
}

impl RosMessage for Odometry {
    const TYPE: &'static str = "nav_msgs/Odometry";
    fn encode(&self, w: &mut Writer) {
        self.header.encode(w);
        w.string(&self.child_frame_id);
        w.f64s(&self.position);
        w.f64s(&self.orientation);
        w.f64s(&self.pose_covariance);
        w.f64s(&self.linear);
        w.f64s(&self.angular);
        w.f64s(&self.twist_covariance);
    }
    fn decode(r: &mut Reader<'_>) -> Result<Self, DecodeError> {
        Ok(Self {
            header: Header::decode(r)?,
            child_frame_id: r.string()?,
            position: r.f64s()?,
            orientation: r.f64s()?,
            pose_covariance: r.f64s()?,
            linear: r.f64s()?,
            angular: r.f64s()?,
            twist_covariance: r.f64s()?,
        })
    }
    fn is_finite(&self) -> bool {
        // Covariances are not used and may legitimately hold -1 or large markers; only the state counts.
        finite(&self.position) && finite(&self.orientation) && finite(&self.linear) && finite(&self.angular)
    }
}

/// `geometry_msgs/PoseStamped`.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseStamped {
    pub header: Header,
    pub position: [f64; 3],
    pub orientation: [f64; 4],
}

impl RosMessage for PoseStamped {
    const TYPE: &'static str = "geometry_msgs/PoseStamped";
    fn encode(&self, w: &mut Writer) {
        self.header.encode(w);
        w.f64s(&self.position);
        w.f64s(&self.orientation);
    }
    fn decode(r: &mut Reader<'_>) -> Result<Self, DecodeError> {
        Ok(Self {
            header: Header::decode(r)?,
            position: r.f64s()?,
            orientation: r.f64s()?,
        })
    }
    fn is_finite(&self) -> bool {
        finite(&self.position) && finite(&self.orientation)
    }
}

/// One point of a `trajectory_msgs/MultiDOFJointTrajectory`, reduced to its first joint
/// (the UAV's body): the others are kept only so the message round-trips.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TrajectoryPoint {
    /// `transforms`: translation and rotation (`[x, y, z, w]`) of each joint.
    pub transforms: Vec<([f64; 3], [f64; 4])>,
    /// `velocities`: linear and angular of each joint.
    pub velocities: Vec<([f64; 3], [f64; 3])>,
    /// `accelerations`: linear and angular of each joint.
    pub accelerations: Vec<([f64; 3], [f64; 3])>,
    /// `time_from_start` in nanoseconds (ROS `duration`, may be negative).
    pub time_from_start_ns: i64,
}

/// `trajectory_msgs/MultiDOFJointTrajectory`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MultiDofTrajectory {
    pub header: Header,
    pub joint_names: Vec<String>,
    pub points: Vec<TrajectoryPoint>,
}

impl RosMessage for MultiDofTrajectory {
    const TYPE: &'static str = "trajectory_msgs/MultiDOFJointTrajectory";
    fn encode(&self, w: &mut Writer) {
        self.header.encode(w);
        w.len(self.joint_names.len());
        self.joint_names.iter().for_each(|n| w.string(n));
        w.len(self.points.len());
        for p in &self.points {
            w.len(p.transforms.len());
            for (t, q) in &p.transforms {
                w.f64s(t);
                w.f64s(q);
            }
            for twists in [&p.velocities, &p.accelerations] {
                w.len(twists.len());
                for (l, a) in twists {
                    w.f64s(l);
                    w.f64s(a);
                }
            }
            w.i32(p.time_from_start_ns.div_euclid(1_000_000_000) as i32);
            w.i32(p.time_from_start_ns.rem_euclid(1_000_000_000) as i32);
        }
    }
    fn decode(r: &mut Reader<'_>) -> Result<Self, DecodeError> {
        let header = Header::decode(r)?;
        let names = r.len(4)?;
        let joint_names = (0..names).map(|_| r.string()).collect::<Result<_, _>>()?;
        let n = r.len(20)?;
        let mut points = Vec::with_capacity(n);
        for _ in 0..n {
            let k = r.len(56)?;
            let transforms = (0..k)
                .map(|_| Ok((r.f64s()?, r.f64s()?)))
                .collect::<Result<_, DecodeError>>()?;
            let k = r.len(48)?;
            let velocities = (0..k)
                .map(|_| Ok((r.f64s()?, r.f64s()?)))
                .collect::<Result<_, DecodeError>>()?;
            let k = r.len(48)?;
            let accelerations = (0..k)
                .map(|_| Ok((r.f64s()?, r.f64s()?)))
                .collect::<Result<_, DecodeError>>()?;
            let secs = r.i32()?;
            let nsecs = r.i32()?;
            let time_from_start_ns = i64::from(secs) * 1_000_000_000 + i64::from(nsecs);
            points.push(TrajectoryPoint {
                transforms,
                velocities,
                accelerations,
                time_from_start_ns,
            });
        }
        Ok(Self {
            header,
            joint_names,
            points,
        })
    }
    fn is_finite(&self) -> bool {
        self.points.iter().all(|p| {
            p.transforms.iter().all(|(t, q)| finite(t) && finite(q))
                && p.velocities
                    .iter()
                    .chain(&p.accelerations)
                    .all(|(l, a)| finite(l) && finite(a))
        })
    }
}

/// `mav_msgs/RollPitchYawrateThrust`: roll and pitch in the heading (yaw) frame, thrust in newtons.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RollPitchYawrateThrust {
    pub header: Header,
    pub roll: f64,
    pub pitch: f64,
    pub yaw_rate: f64,
    pub thrust: [f64; 3],
}

impl RosMessage for RollPitchYawrateThrust {
    const TYPE: &'static str = "mav_msgs/RollPitchYawrateThrust";
    fn encode(&self, w: &mut Writer) {
        self.header.encode(w);
        w.f64(self.roll);
        w.f64(self.pitch);
        w.f64(self.yaw_rate);
        w.f64s(&self.thrust);
    }
    fn decode(r: &mut Reader<'_>) -> Result<Self, DecodeError> {
        Ok(Self {
            header: Header::decode(r)?,
            roll: r.f64()?,
            pitch: r.f64()?,
            yaw_rate: r.f64()?,
            thrust: r.f64s()?,
        })
    }
    fn is_finite(&self) -> bool {
        finite(&[self.roll, self.pitch, self.yaw_rate]) && finite(&self.thrust)
    }
}

/// `edge_mpc_msgs/CommandLatency`: the UAV's report of when a command arrived (d3).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CommandLatency {
    pub header: Header,
    /// `header.seq` of the command.
    pub command_seq: u32,
    /// `header.stamp` of the command.
    pub command_stamp: Time,
    /// When the command arrived at the UAV.
    pub received: Time,
}

impl RosMessage for CommandLatency {
    const TYPE: &'static str = "edge_mpc_msgs/CommandLatency";
    fn encode(&self, w: &mut Writer) {
        self.header.encode(w);
        w.u32(self.command_seq);
        w.time(self.command_stamp);
        w.time(self.received);
    }
    fn decode(r: &mut Reader<'_>) -> Result<Self, DecodeError> {
        Ok(Self {
            header: Header::decode(r)?,
            command_seq: r.u32()?,
            command_stamp: r.time()?,
            received: r.time()?,
        })
    }
    fn is_finite(&self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round_trip<M: RosMessage + PartialEq + std::fmt::Debug>(m: M) {
        let bytes = m.to_bytes();
        assert_eq!(M::from_bytes(&bytes).as_ref(), Ok(&m));
        assert!(
            M::from_bytes(&bytes[..bytes.len() - 1]).is_err(),
            "{} truncated",
            M::TYPE
        );
        let mut longer = bytes.clone();
        longer.push(0);
        assert!(M::from_bytes(&longer).is_err(), "{} with trailing bytes", M::TYPE);
    }

    #[test]
    fn messages_round_trip_and_refuse_bad_lengths() {
        let header = Header {
            seq: 3,
            stamp: Time { sec: 5, nsec: 6 },
            frame_id: "world".into(),
        };
        round_trip(Odometry {
            header: header.clone(),
            position: [1.0, 2.0, 3.0],
            ..Odometry::default()
        });
        round_trip(PoseStamped {
            header: header.clone(),
            position: [1.0, 2.0, 3.0],
            orientation: [0.0, 0.0, 0.0, 1.0],
        });
        round_trip(RollPitchYawrateThrust {
            header: header.clone(),
            roll: 0.1,
            pitch: -0.2,
            yaw_rate: 0.0,
            thrust: [0.0, 0.0, 7.0],
        });
        round_trip(CommandLatency {
            header: header.clone(),
            command_seq: 9,
            command_stamp: Time { sec: 1, nsec: 2 },
            received: Time::now(),
        });
        round_trip(MultiDofTrajectory {
            header,
            joint_names: vec!["base_link".into()],
            points: vec![TrajectoryPoint {
                transforms: vec![([1.0, 2.0, 3.0], [0.0, 0.0, 0.0, 1.0])],
                velocities: vec![([0.5, 0.0, 0.0], [0.0; 3])],
                accelerations: vec![],
                time_from_start_ns: -1_500_000_000,
            }],
        });
    }

    #[test]
    fn odometry_layout_is_the_ros_one() {
        // header (4 + 8 + 4) + child_frame_id (4) + pose (7 + 36) * 8 + twist (6 + 36) * 8
        assert_eq!(Odometry::default().to_bytes().len(), 16 + 4 + 43 * 8 + 42 * 8);
    }

    #[test]
    fn non_finite_state_is_detected() {
        let mut odom = Odometry::default();
        assert!(odom.is_finite());
        odom.linear[1] = f64::NAN;
        assert!(!odom.is_finite());
    }
}
