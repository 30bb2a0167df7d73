"""The ROS 2 plumbing every node imports: topic names, types, rates and QoS (topics), message
conversion (convert), parameter declaration from the cores' dataclasses (ros_params), the node
entry point and executor (node_main), the offboard controllers' base node (offboard_node), /tf,
/clock and input diagnostics, and the loops' deadline monitor (deadline, ROS-free).

Imports only omni_model and rclpy: the node modules of each package import this and their own core.
"""
