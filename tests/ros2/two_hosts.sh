#!/usr/bin/env bash
# Two hosts on one machine: network namespaces "perception" (10.200.0.1) and "robot"
# (10.200.0.2) joined by a veth pair, inside a private network and mount namespace
# (the addresses exist only there; nothing reaches the real network).
#   1. the node on perception, rclpy on robot (default discovery range): robot sees the
#      node and its /diagnostics;
#   2. the node with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST: rclpy on robot sees
#      nothing, rclpy on perception sees the node and its /diagnostics.
# Usage (root): two_hosts.sh GEOREF MODEL PYTHON    (with the env of tests/ros2/env.sh)
set -euo pipefail
if [ "${GEOREF_TWO_HOSTS:-}" != 1 ]; then
    exec unshare -n -m --propagation private env GEOREF_TWO_HOSTS=1 bash "$0" "$@"
fi
GEOREF=$1 MODEL=$2 PY=$3
PEER="$(dirname "$0")/../python/ros2_peer.py"
WORK=$(mktemp -d)
# Our own /run/netns, so that `ip netns` leaves no trace outside this mount namespace.
mkdir -p /run/netns
mount -t tmpfs tmpfs /run/netns
ip netns add perception
ip netns add robot
ip link add veth-perception type veth peer name veth-robot
ip link set veth-perception netns perception
ip link set veth-robot netns robot
i=1
for host in perception robot; do
    ip -n $host addr add 10.200.0.$i/24 dev veth-$host
    ip -n $host link set veth-$host up
    ip -n $host link set lo up
    ip -n $host link set lo multicast on
    # SPDP multicast goes between the hosts, over the veth.
    ip -n $host route add 224.0.0.0/4 dev veth-$host
    i=$((i + 1))
done

node_pid=
start_node() { # start_node LOG [VAR=VALUE...]
    local log=$1; shift
    ip netns exec perception env RUST_LOG=info,rustdds=warn,ros2_client=warn "$@" \
        "$GEOREF" node --params config/georef.yaml -p "model_path:=$MODEL" -p diagnostics_period:=0.5 \
        2> "$log" &
    node_pid=$!
    for _ in $(seq 300); do grep -qs "inputs /camera/camera_info" "$log" && return 0; sleep 0.1; done
    echo "the node did not start:"; cat "$log"; return 1
}
stop_node() {
    kill -TERM "$node_pid"
    local rc=0; wait "$node_pid" || rc=$?
    [ $rc = 0 ] || { echo "the node exited with $rc at SIGTERM"; return 1; }
}

echo "== default discovery range: node on perception, rclpy on robot"
start_node "$WORK/node1.log"
ip netns exec robot "$PY" "$PEER" sees
stop_node

echo "== ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST on the node"
start_node "$WORK/node2.log" ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
ip netns exec robot "$PY" "$PEER" blind &
blind=$!
ip netns exec perception env ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST "$PY" "$PEER" sees
wait $blind
stop_node
rm -rf "$WORK"
echo "two hosts ok"
