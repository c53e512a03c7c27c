//! Message definitions (the `.msg` files under `controller-image/ros/msg/`) and their ROS
//! MD5 sums, computed as genmsg does.
//!
//! Pure functions of the definitions' texts. The build script includes this file to
//! generate the codecs (`msgs::generated`), so the wire format, the MD5 sum and the
//! `message_definition` a node sends all come from the one `.msg` file.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use md5::{Digest, Md5};

/// Definitions by full type name (`nav_msgs/Odometry`) to the text of the `.msg` file.
pub type Definitions = BTreeMap<String, String>;

/// ROS' built-in field types.
pub const BUILTINS: &[&str] = &[
    "bool", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64", "float32", "float64", "string",
    "time", "duration", "char", "byte",
];

/// One meaningful line of a `.msg` file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Line<'a> {
    /// `type NAME=value`.
    Constant {
        /// The type, a built-in.
        ty: &'a str,
        /// The constant's name.
        name: &'a str,
        /// The value as written (a string constant keeps everything after `=`).
        value: &'a str,
    },
    /// `type name`, where the type may carry `[]` or `[N]`.
    Field {
        /// The type as written.
        ty: &'a str,
        /// The field's name.
        name: &'a str,
    },
}

/// The constants and fields of a definition, comments and blank lines dropped.
pub fn lines(text: &str) -> impl Iterator<Item = Line<'_>> {
    text.lines().filter_map(|raw| {
        let (ty, rest) = raw.trim().split_once(char::is_whitespace)?;
        if ty.starts_with('#') {
            return None;
        }
        if let Some((name, value)) = rest.split_once('=') {
            // genmsg: a string constant's value is the rest of the line, comments included.
            let value = if ty == "string" {
                value.trim()
            } else {
                value.split('#').next().unwrap_or("").trim()
            };
            return Some(Line::Constant {
                ty,
                name: name.trim(),
                value,
            });
        }
        let name = rest.split('#').next().unwrap_or("").trim();
        Some(Line::Field { ty, name })
    })
}

/// The type of a field without its array suffix.
pub fn base_type(ty: &str) -> &str {
    ty.split('[').next().unwrap_or(ty)
}

/// The full name of a field's message type, as ROS resolves it inside `package`.
pub fn resolve(package: &str, base: &str) -> String {
    if base == "Header" {
        "std_msgs/Header".into()
    } else if base.contains('/') {
        base.into()
    } else {
        format!("{package}/{base}")
    }
}

fn definition<'a>(defs: &'a Definitions, full: &str) -> Result<&'a str, String> {
    defs.get(full)
        .map(String::as_str)
        .ok_or_else(|| format!("unknown message type {full}"))
}

/// Computes the MD5 sum of a type, as genmsg's `compute_md5_text`.
pub fn compute_md5(defs: &Definitions, full: &str) -> Result<String, String> {
    let text = definition(defs, full)?;
    let package = full.split('/').next().unwrap_or("");
    let mut constants = String::new();
    let mut fields = String::new();
    for line in lines(text) {
        match line {
            Line::Constant { ty, name, value } => {
                let _ = writeln!(constants, "{ty} {name}={value}");
            }
            Line::Field { ty, name } => {
                let base = base_type(ty);
                if BUILTINS.contains(&base) {
                    let _ = writeln!(fields, "{ty} {name}");
                } else {
                    let _ = writeln!(fields, "{} {name}", compute_md5(defs, &resolve(package, base))?);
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

/// The definition with its dependencies appended, as genmsg's `compute_full_text` writes it
/// (the `message_definition` of roscpp and rospy nodes).
pub fn full_definition(defs: &Definitions, full: &str) -> Result<String, String> {
    fn deps(defs: &Definitions, full: &str, out: &mut Vec<String>) -> Result<(), String> {
        let package = full.split('/').next().unwrap_or("");
        for line in lines(definition(defs, full)?) {
            if let Line::Field { ty, .. } = line {
                let base = base_type(ty);
                if !BUILTINS.contains(&base) {
                    let dep = resolve(package, base);
                    if !out.contains(&dep) {
                        out.push(dep.clone());
                        deps(defs, &dep, out)?;
                    }
                }
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    deps(defs, full, &mut out)?;
    // genmsg's compute_full_text: each text as the file has it, a newline after each,
    // the last newline dropped.
    let mut text = format!("{}\n", definition(defs, full)?);
    for dep in out {
        let _ = write!(text, "{}\nMSG: {dep}\n{}\n", "=".repeat(80), definition(defs, &dep)?);
    }
    text.pop();
    Ok(text)
}

/// Reads `DIR/<package>/<Type>.msg` for every package directory under `dir`.
pub fn read_dir(dir: &Path) -> std::io::Result<Definitions> {
    let mut defs = Definitions::new();
    for pkg in std::fs::read_dir(dir)? {
        let pkg = pkg?.path();
        if !pkg.is_dir() {
            continue;
        }
        let package = pkg.file_name().and_then(|n| n.to_str()).unwrap_or_default().to_owned();
        for file in std::fs::read_dir(&pkg)? {
            let file = file?.path();
            if file.extension().is_some_and(|e| e == "msg") {
                let name = file.file_stem().and_then(|n| n.to_str()).unwrap_or_default();
                defs.insert(format!("{package}/{name}"), std::fs::read_to_string(&file)?);
            }
        }
    }
    Ok(defs)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn repo_definitions() -> Definitions {
        read_dir(&Path::new(env!("CARGO_MANIFEST_DIR")).join("msg")).unwrap_or_else(|e| panic!("msg/: {e}"))
    }

    #[test]
    fn md5_sums_match_ros() {
        let defs = repo_definitions();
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
            assert_eq!(compute_md5(&defs, ty).as_deref(), Ok(md5), "{ty}");
        }
    }

    #[test]
    fn constants_count_in_the_sum_as_genmsg_writes_them() {
        // None of the repo's definitions has a constant. The sum genmsg 0.6 computes for
        // this one (`genmsg.gentools.compute_md5`; its text is "uint8 OK=0\nstring S=a # b\nint32 code").
        let mut defs = Definitions::new();
        defs.insert(
            "x/Status".into(),
            "uint8 OK = 0 # fine\nstring S= a # b\nint32 code\n".into(),
        );
        let got: Vec<Line<'_>> = lines(&defs["x/Status"]).collect();
        assert_eq!(
            got,
            vec![
                Line::Constant {
                    ty: "uint8",
                    name: "OK",
                    value: "0"
                },
                Line::Constant {
                    ty: "string",
                    name: "S",
                    value: "a # b"
                },
                Line::Field {
                    ty: "int32",
                    name: "code"
                },
            ]
        );
        assert_eq!(
            compute_md5(&defs, "x/Status").as_deref(),
            Ok("0a757990030253e57bab95e7df5e7838")
        );
    }

    #[test]
    fn full_definition_lists_dependencies_once() {
        let text = full_definition(&repo_definitions(), "nav_msgs/Odometry").unwrap_or_default();
        assert_eq!(text.matches("MSG: std_msgs/Header").count(), 1);
        assert_eq!(text.matches("MSG: geometry_msgs/Point\n").count(), 1);
        assert!(text.starts_with("# This represents"));
    }

    #[test]
    fn definitions_are_the_installed_ones() {
        // Where Debian's message packages are installed, the copies in the repo must match them.
        for (name, text) in repo_definitions() {
            let (pkg, ty) = name.split_once('/').unwrap_or_default();
            if let Ok(installed) = std::fs::read_to_string(format!("/usr/share/{pkg}/msg/{ty}.msg")) {
                assert_eq!(installed, text, "{name} differs from the installed definition");
            }
        }
    }

    #[test]
    fn an_unknown_dependency_is_an_error() {
        let mut defs = Definitions::new();
        defs.insert("x/A".into(), "x/B b\n".into());
        assert_eq!(compute_md5(&defs, "x/A"), Err("unknown message type x/B".into()));
    }
}
