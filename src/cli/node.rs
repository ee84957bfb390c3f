//! `georef node`: the live ROS 2 node `georef_refiner`.

use georef::ros::args::RosArgs;
use georef::ros::node::{self, NodeSetup};
use std::path::PathBuf;

/// Arguments of `georef node`.
#[derive(clap::Args)]
#[command(after_help = "ROS arguments are accepted as ros2 run takes them, e.g.\n  \
    georef node --params config/georef.yaml --ros-args -r /georef/detections:=/detector/out -p iterations:=2 -r __ns:=/robot")]
pub struct Args {
    /// ROS 2 params file (`georef_refiner: ros__parameters: ...`).
    #[arg(long, value_name = "YAML")]
    params: Option<PathBuf>,
    /// Topic remapping FROM:=TO (repeatable; `__ns:=/ns` and `__node:=name` too).
    #[arg(long = "remap", short = 'r', value_name = "FROM:=TO")]
    remap: Vec<String>,
    /// Parameter override NAME:=VALUE (repeatable).
    #[arg(long = "param", short = 'p', value_name = "NAME:=VALUE")]
    param: Vec<String>,
    /// `--ros-args ...` and bare `FROM:=TO` remappings.
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, value_name = "ROS_ARGS")]
    ros_args: Vec<String>,
}

/// Runs the node until SIGINT or SIGTERM.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut all: Vec<String> = Vec::new();
    for r in &args.remap {
        all.extend(["-r".to_string(), r.clone()]);
    }
    for p in &args.param {
        all.extend(["-p".to_string(), p.clone()]);
    }
    all.extend(args.ros_args.iter().cloned());
    let ros_args = RosArgs::parse(&all)?;
    node::run(NodeSetup { params_file: args.params, ros_args })
}
