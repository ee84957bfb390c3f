# Source after tests/ros2/setup.sh: puts the pip-installed ROS 2 Jazzy and the colcon
# workspace (georef_msgs, vision_msgs) on the paths rclpy and ros2 tools read.
_georef_root=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
export AMENT_PREFIX_PATH="$_georef_root/.ros2-ws/install:$_georef_root/.ros2-venv"
export LD_LIBRARY_PATH="$_georef_root/.ros2-ws/install/lib:$_georef_root/.ros2-venv/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
export PYTHONPATH="$_georef_root/.ros2-ws/install/lib/python3.11/site-packages${PYTHONPATH:+:$PYTHONPATH}"
export RMW_IMPLEMENTATION=rmw_fastrtps_cpp
export GEOREF_ROS2_PYTHON="$_georef_root/.ros2-venv/bin/python"
unset _georef_root
