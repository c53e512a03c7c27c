//! Message definitions (the `.msg` files under `controller-image/controller/msg/`) and
//! their ROS MD5 sums, computed as genmsg does.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::sync::OnceLock;

use md5::{Digest, Md5};

macro_rules! msg {
    ($pkg:literal, $name:literal) => {
        (
            concat!($pkg, "/", $name),
            include_str!(concat!("../msg/", $pkg, "/", $name, ".msg")),
        )
    };
}

/// Every message definition the controller knows, by full type name.
pub const DEFINITIONS: &[(&str, &str)] = &[
    msg!("std_msgs", "Header"),
    msg!("geometry_msgs", "Point"),
    msg!("geometry_msgs", "Quaternion"),
    msg!("geometry_msgs", "Pose"),
    msg!("geometry_msgs", "PoseStamped"),
    msg!("geometry_msgs", "PoseWithCovariance"),
    msg!("geometry_msgs", "Vector3"),
    msg!("geometry_msgs", "Twist"),
    msg!("geometry_msgs", "TwistWithCovariance"),
    msg!("geometry_msgs", "Transform"),
    msg!("nav_msgs", "Odometry"),
    msg!("trajectory_msgs", "MultiDOFJointTrajectory"),
    msg!("trajectory_msgs", "MultiDOFJointTrajectoryPoint"),
    msg!("mav_msgs", "RollPitchYawrateThrust"),
    msg!("edge_mpc_msgs", "CommandLatency"),
];

const BUILTINS: &[&str] = &[
    "bool", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64", "float32", "float64", "string",
    "time", "duration", "char", "byte",
];

/// The MD5 sum and full definition (with dependencies) of a message type.
#[derive(Debug, Clone)]
pub struct MsgInfo {
    /// ROS MD5 sum, 32 hex digits.
    pub md5: String,
    /// The text sent as `message_definition` in connection headers.
    pub full_definition: String,
}

enum Line<'a> {
    Constant(&'a str),
    Field { ty: &'a str, name: &'a str },
}

fn lines(text: &str) -> impl Iterator<Item = Line<'_>> {
    text.lines().filter_map(|raw| {
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            return None;
        }
        let (ty, rest) = line.split_once(char::is_whitespace)?;
        let rest = rest.trim();
        if rest.contains('=') {
            Some(Line::Constant(line))
        } else {
            Some(Line::Field { ty, name: rest })
        }
    })
}

fn base_type(ty: &str) -> &str {
    ty.split('[').next().unwrap_or(ty)
}

/// The full name of a field's message type, as ROS resolves it inside `package`.
fn resolve(package: &str, base: &str) -> String {
    if base == "Header" {
        "std_msgs/Header".into()
    } else if base.contains('/') {
        base.into()
    } else {
        format!("{package}/{base}")
    }
}

fn definition(full: &str) -> Result<&'static str, String> {
    DEFINITIONS
        .iter()
        .find(|(n, _)| *n == full)
        .map(|(_, t)| *t)
        .ok_or_else(|| format!("unknown message type {full}"))
}

/// Computes the MD5 sum of a type, as genmsg's `compute_md5_text`.
pub fn compute_md5(full: &str) -> Result<String, String> {
    let text = definition(full)?;
    let package = full.split('/').next().unwrap_or("");
    let mut constants = String::new();
    let mut fields = String::new();
    for line in lines(text) {
        match line {
            Line::Constant(c) => {
                // genmsg normalises "type NAME = value" to "type NAME=value".
                let (lhs, value) = c.split_once('=').unwrap_or((c, ""));
                let _ = writeln!(
                    constants,
                    "{}={}",
                    lhs.split_whitespace().collect::<Vec<_>>().join(" "),
                    value.trim()
                );
            }
            Line::Field { ty, name } => {
                let base = base_type(ty);
                if BUILTINS.contains(&base) {
                    let _ = writeln!(fields, "{ty} {name}");
                } else {
                    let _ = writeln!(fields, "{} {name}", compute_md5(&resolve(package, base))?);
                }
            }
        }
    }
    let text = format!("{constants}{fields}");
    let digest = Md5::digest(text.trim().as_bytes());
    Ok(digest.iter().fold(String::new(), |mut s, b| {
        let _ = write!(s, "{b:02x}");
        s
    }))
}

/// The definition with its dependencies appended, as `gendeps --cat` prints it.
pub fn full_definition(full: &str) -> Result<String, String> {
    fn deps(full: &str, out: &mut Vec<String>) -> Result<(), String> {
        let package = full.split('/').next().unwrap_or("");
        for line in lines(definition(full)?) {
            if let Line::Field { ty, .. } = line {
                let base = base_type(ty);
                if !BUILTINS.contains(&base) {
                    let dep = resolve(package, base);
                    if !out.contains(&dep) {
                        out.push(dep.clone());
                        deps(&dep, out)?;
                    }
                }
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    deps(full, &mut out)?;
    let mut text = definition(full)?.trim_end().to_owned();
    for dep in out {
        let _ = write!(
            text,
            "\n{}\nMSG: {dep}\n{}",
            "=".repeat(80),
            definition(&dep)?.trim_end()
        );
    }
    text.push('\n');
    Ok(text)
}

/// The MD5 sum and full definition of a known type, computed once.
pub fn info(full: &str) -> &'static MsgInfo {
    static CACHE: OnceLock<HashMap<&'static str, MsgInfo>> = OnceLock::new();
    let cache = CACHE.get_or_init(|| {
        DEFINITIONS
            .iter()
            .map(|(name, _)| {
                let info = MsgInfo {
                    md5: compute_md5(name).unwrap_or_else(|e| panic!("bad built-in definition {name}: {e}")),
                    full_definition: full_definition(name)
                        .unwrap_or_else(|e| panic!("bad built-in definition {name}: {e}")),
                };
                (*name, info)
            })
            .collect()
    });
    cache
        .get(full)
        .unwrap_or_else(|| panic!("message type {full} is not among the built-in definitions"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn md5_sums_match_ros() {
        for (ty, md5) in [
            ("std_msgs/Header", "2176decaecbce78abc3b96ef049fabed"),
            ("geometry_msgs/Vector3", "4a842b65f413084dc2b10fb484ea7f17"),
            ("geometry_msgs/PoseStamped", "d3812c3cbc69362b77dc0b19b345f8f5"),
            ("nav_msgs/Odometry", "cd5e73d190d741a2f92e81eda573aca7"),
            (
                "trajectory_msgs/MultiDOFJointTrajectory",
                "ef145a45a5f47b77b7f5cdde4b16c942",
            ),
            ("mav_msgs/RollPitchYawrateThrust", "10a56a30857affade0889a3662fc2bc9"),
            // As genpy computes it from msg/edge_mpc_msgs/CommandLatency.msg.
            ("edge_mpc_msgs/CommandLatency", "3c257b1d53ff5e96a8b043988b06164c"),
        ] {
            assert_eq!(compute_md5(ty).as_deref(), Ok(md5), "{ty}");
        }
    }

    #[test]
    fn full_definition_lists_dependencies_once() {
        let text = full_definition("nav_msgs/Odometry").unwrap_or_default();
        assert_eq!(text.matches("MSG: std_msgs/Header").count(), 1);
        assert_eq!(text.matches("MSG: geometry_msgs/Point\n").count(), 1);
        assert!(text.starts_with("# This represents"));
    }

    #[test]
    fn definitions_are_the_installed_ones() {
        // Where Debian's message packages are installed, the copies in the repo must match them.
        for (name, text) in DEFINITIONS {
            let (pkg, ty) = name.split_once('/').unwrap_or_default();
            if let Ok(installed) = std::fs::read_to_string(format!("/usr/share/{pkg}/msg/{ty}.msg")) {
                assert_eq!(&installed, text, "{name} differs from the installed definition");
            }
        }
    }
}
