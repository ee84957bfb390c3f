#!/bin/sh
# Runs a command in a private network namespace whose only interface is a loopback
# with multicast, so DDS discovery works and nothing leaks to (or from) the host.
#   tests/netns.sh python3 tests/python/node_interop.py
# Needs root (or CAP_SYS_ADMIN): unshare -n.
set -eu
if [ "${GEOREF_IN_NETNS:-}" != 1 ]; then
    exec unshare -n env GEOREF_IN_NETNS=1 sh "$0" "$@"
fi
ip link set lo up
ip link set lo multicast on
# Multicast sends need a route; the namespace has none until lo has one.
ip route add 224.0.0.0/4 dev lo 2>/dev/null || true
exec "$@"
