"""Motion-capture protocol servers written from the vendors' protocol descriptions (QTM RT, NatNet, VRPN).

They stand in for a mocap system in tests and offline runs (``qtm_test_server``, ``natnet_test_server``;
tests/protocol/): the bridge's real client libraries connect to them as to the vendor's software.  They are
no part of a flight, so they live with the command-line floor, not in omni_mocap_bridge.
"""
