"""ROS-free vehicle model: parameters, rotor geometries, thrust/torque maps, rotations.

Nothing here imports rclpy; the controllers, allocator, plant and observer all
build on it.
"""

from omni_model.geometry import (
    BUILTIN_GEOMETRIES,
    RotorGeometry,
    cubic_octorotor,
    geometry_from_yaml,
    octahedron_hexarotor,
    resolve_geometry,
    simplified_wrench_map,
    wrench_map,
)
from omni_model.params import ParameterError
from omni_model.paths import default_params_dir, default_vehicle_file, params_file
from omni_model.vehicle import (
    BodyParams,
    MotorParams,
    RotorParams,
    Vehicle,
    load_vehicle,
    vehicle_from_mapping,
    vehicle_from_parameters,
)

__all__ = [
    "BUILTIN_GEOMETRIES",
    "BodyParams",
    "MotorParams",
    "ParameterError",
    "RotorGeometry",
    "RotorParams",
    "Vehicle",
    "cubic_octorotor",
    "default_params_dir",
    "default_vehicle_file",
    "geometry_from_yaml",
    "load_vehicle",
    "octahedron_hexarotor",
    "params_file",
    "resolve_geometry",
    "simplified_wrench_map",
    "vehicle_from_mapping",
    "vehicle_from_parameters",
    "wrench_map",
]
