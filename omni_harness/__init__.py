"""The one closed-loop harness (L2): the ROS-free flight of every scenario (runner, the compiled
onboard segment), the MAVLink link flight (sim_link) and the vehicle side behind an emulated flight
computer (vehicle_side), metrics, the gains files, graph parameters as run configurations
(node_params) and the ROS-free benchmarks.

Imports the cores (omni_model and the L1 packages); nothing here imports ROS or omni_bringup.
"""
