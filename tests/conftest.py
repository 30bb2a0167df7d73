"""The tests' shared helpers (child_process, mocap_node_probe, oracles/) import from this folder.

The suite is laid out by floor: unit/<package>/ (one core, no ROS), closed_loop/ (flights of the
harness), graph/ (real nodes in separate processes over DDS), protocol/ (MAVLink and mocap peers
and servers).  pytest puts this folder on sys.path because this file is here (rootdir conftest).
"""

import os

# The tests' own participants (monitors, probes) and every process they start use the graph's
# transport (omni_bringup.graph): loopback UDP, no shared-memory segments left behind by a killed
# process in /dev/shm.
os.environ.setdefault("FASTDDS_BUILTIN_TRANSPORTS", "UDPv4")
