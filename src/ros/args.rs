//! ROS 2 command-line arguments: remapping, parameter overrides, namespace, node name.
//!
//! Accepts what `ros2 run` users type (`--ros-args -r from:=to -p name:=value
//! --params-file F`, `__ns:=/x`, `__node:=y`) plus the shorter `--remap from:=to`, so
//! the node can be started from a launch file unchanged.

use std::path::PathBuf;

/// Why the ROS arguments could not be understood.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ArgsError {
    /// A flag that needs a value came last.
    #[error("{0} needs a value")]
    MissingValue(String),
    /// A remapping or parameter override without `:=`.
    #[error("expected FROM:=TO or NAME:=VALUE, got {0:?}")]
    NoAssignment(String),
    /// An argument that is none of the accepted forms.
    #[error("unexpected argument {0:?} (accepted: -r/--remap A:=B, -p/--param N:=V, --params-file F, __ns:=NS, __node:=NAME, --ros-args, --)")]
    Unexpected(String),
}

/// The parsed ROS arguments of one node.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RosArgs {
    /// Topic remappings `from → to`, applied in order, first match wins (as rcl does).
    pub remaps: Vec<(String, String)>,
    /// Parameter overrides `name → value text` (YAML scalar syntax), applied after files.
    pub params: Vec<(String, String)>,
    /// Params files given with `--params-file`, loaded before the overrides.
    pub params_files: Vec<PathBuf>,
    /// The node namespace (`__ns:=`), absolute.
    pub namespace: Option<String>,
    /// The node name (`__node:=`).
    pub node_name: Option<String>,
}

fn split_assignment(s: &str) -> Result<(String, String), ArgsError> {
    s.split_once(":=")
        .map(|(a, b)| (a.trim().to_string(), b.trim().to_string()))
        .filter(|(a, _)| !a.is_empty())
        .ok_or_else(|| ArgsError::NoAssignment(s.to_string()))
}

impl RosArgs {
    /// Parses the arguments; `--ros-args` and `--` are markers and may appear anywhere.
    pub fn parse<I, S>(args: I) -> Result<RosArgs, ArgsError>
    where
        I: IntoIterator<Item = S>,
        S: AsRef<str>,
    {
        let mut out = RosArgs::default();
        let args: Vec<String> = args.into_iter().map(|s| s.as_ref().to_string()).collect();
        let mut i = 0;
        while i < args.len() {
            let a = args[i].as_str();
            let mut value = |flag: &str| -> Result<String, ArgsError> {
                i += 1;
                args.get(i).cloned().ok_or_else(|| ArgsError::MissingValue(flag.to_string()))
            };
            match a {
                "--ros-args" | "--" => {}
                "-r" | "--remap" => {
                    let v = value(a)?;
                    out.push_assignment(&v)?;
                }
                "-p" | "--param" => {
                    let v = value(a)?;
                    out.params.push(split_assignment(&v)?);
                }
                "--params-file" => out.params_files.push(PathBuf::from(value(a)?)),
                _ if a.starts_with("--remap=") => out.push_assignment(&a["--remap=".len()..])?,
                _ if a.contains(":=") && !a.starts_with('-') => out.push_assignment(a)?,
                _ => return Err(ArgsError::Unexpected(a.to_string())),
            }
            i += 1;
        }
        Ok(out)
    }

    fn push_assignment(&mut self, s: &str) -> Result<(), ArgsError> {
        let (from, to) = split_assignment(s)?;
        match from.as_str() {
            "__ns" => self.namespace = Some(normalize_namespace(&to)),
            "__node" | "__name" => self.node_name = Some(to),
            _ => self.remaps.push((from, to)),
        }
        Ok(())
    }
}

/// `ns`, `/ns/` and `/ns` all mean the absolute namespace `/ns`; empty means `/`.
pub fn normalize_namespace(ns: &str) -> String {
    let trimmed = ns.trim().trim_matches('/');
    format!("/{trimmed}")
}

/// Resolves a topic name against the node's namespace and name, then applies remaps.
///
/// `~/x` is private (`/ns/node/x`), `x` relative (`/ns/x`), `/x` absolute. A remap rule
/// matches either the name as written or its resolved form, and its target is resolved
/// the same way.
pub fn resolve_topic(name: &str, namespace: &str, node: &str, remaps: &[(String, String)]) -> String {
    let resolve = |n: &str| -> String {
        let ns = namespace.trim_end_matches('/');
        if let Some(rest) = n.strip_prefix("~/") {
            format!("{ns}/{node}/{rest}")
        } else if n == "~" {
            format!("{ns}/{node}")
        } else if n.starts_with('/') {
            n.to_string()
        } else {
            format!("{ns}/{n}")
        }
    };
    let full = resolve(name);
    for (from, to) in remaps {
        if from == name || resolve(from) == full {
            return resolve(to);
        }
    }
    full
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_ros_args_and_short_forms() {
        let a = RosArgs::parse([
            "--ros-args", "-r", "/camera/camera_info:=/cam/info", "-p", "iterations:=2",
            "--params-file", "p.yaml", "__ns:=robot", "__node:=ref", "--remap", "a:=b", "c:=d",
        ])
        .unwrap();
        assert_eq!(
            a.remaps,
            vec![
                ("/camera/camera_info".into(), "/cam/info".into()),
                ("a".into(), "b".into()),
                ("c".into(), "d".into())
            ]
        );
        assert_eq!(a.params, vec![("iterations".into(), "2".into())]);
        assert_eq!(a.params_files, vec![PathBuf::from("p.yaml")]);
        assert_eq!(a.namespace.as_deref(), Some("/robot"));
        assert_eq!(a.node_name.as_deref(), Some("ref"));
    }

    #[test]
    fn rejects_bad_arguments() {
        assert_eq!(RosArgs::parse(["-r"]), Err(ArgsError::MissingValue("-r".into())));
        assert!(matches!(RosArgs::parse(["-p", "x"]), Err(ArgsError::NoAssignment(_))));
        assert!(matches!(RosArgs::parse(["--bogus"]), Err(ArgsError::Unexpected(_))));
    }

    #[test]
    fn resolves_names_and_remaps() {
        let remaps = vec![
            ("detections".to_string(), "/det".to_string()),
            ("/georef/refined".to_string(), "out".to_string()),
        ];
        assert_eq!(resolve_topic("/a/b", "/", "n", &[]), "/a/b");
        assert_eq!(resolve_topic("x", "/robot", "n", &[]), "/robot/x");
        assert_eq!(resolve_topic("~/x", "/robot", "n", &[]), "/robot/n/x");
        assert_eq!(resolve_topic("x", "/", "n", &[]), "/x");
        assert_eq!(resolve_topic("detections", "/r", "n", &remaps), "/det");
        assert_eq!(resolve_topic("/r/detections", "/r", "n", &remaps), "/det");
        assert_eq!(resolve_topic("/georef/refined", "/r", "n", &remaps), "/r/out");
    }
}
