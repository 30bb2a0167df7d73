"""The `omni` command and the ROS 2 plumbing shared by the nodes."""
