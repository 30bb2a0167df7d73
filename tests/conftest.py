"""The tests' shared helpers (child_process, mocap_node_probe, oracles/) import from this folder.

The suite is laid out by floor: unit/<package>/ (one core, no ROS), closed_loop/ (flights of the
harness), graph/ (real nodes in separate processes over DDS), protocol/ (MAVLink and mocap peers
and servers).  pytest puts this folder on sys.path because this file is here (rootdir conftest).
"""
