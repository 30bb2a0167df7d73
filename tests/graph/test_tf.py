"""/tf for viewers: the tf2_msgs interfaces built here match upstream's, and the frames are right."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from omni_ros import tf
from omni_model.geometry import cubic_octorotor
from omni_model.rotation import quat_from_ros, quat_rotate

VENV = Path(__file__).resolve().parents[2] / ".venv"

# The RIHS01 hash of tf2_msgs/msg/TFMessage in ROS 2 Jazzy (published with the interface): equal
# hashes are what lets RViz, Foxglove and tf2 of a full ROS install match our /tf endpoints.
UPSTREAM_TFMESSAGE_HASH = "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"


def test_tf2_msgs_built_here_has_upstreams_type_hash():
    description = json.loads((VENV / "share" / "tf2_msgs" / "msg" / "TFMessage.json").read_text())
    assert description["type_hashes"][0] == {"type_name": "tf2_msgs/msg/TFMessage",
                                             "hash_string": UPSTREAM_TFMESSAGE_HASH}
    from tf2_msgs.msg import TFMessage  # importable with the venv's rclpy

    assert TFMessage.get_fields_and_field_types() == {"transforms": "sequence<geometry_msgs/TransformStamped>"}


@pytest.mark.parametrize("normal", [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0.3, -0.4, 0.866], [1e-9, 0, -1]])
def test_rotor_frame_z_axis_is_the_disk_normal(normal):
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    q = tf.quat_z_to(n)
    assert np.linalg.norm(q) == pytest.approx(1.0)
    assert np.allclose(quat_rotate(q, np.array([0.0, 0.0, 1.0])), n, atol=1e-9)


def test_static_rotor_transforms_place_each_rotor_of_the_octorotor():
    geometry = cubic_octorotor(0.184)
    from builtin_interfaces.msg import Time

    transforms = tf.rotor_transforms(Time(sec=1), geometry.positions_m, geometry.normals)
    assert [t.child_frame_id for t in transforms] == [f"rotor_{i}" for i in range(1, 9)]
    for t, p, n in zip(transforms, geometry.positions_m, geometry.normals):
        assert t.header.frame_id == "base_link"
        v = t.transform.translation
        assert np.allclose([v.x, v.y, v.z], p)
        r = t.transform.rotation
        assert np.allclose(quat_rotate(quat_from_ros(r.x, r.y, r.z, r.w), np.array([0.0, 0.0, 1.0])), n)


def test_frames_of_a_second_vehicle_are_prefixed():
    assert tf.frame("base_link") == "base_link" and tf.frame("base_link", "/omni") == "base_link"
    assert tf.frame("base_link", "/omni2") == "omni2/base_link"
    assert tf.frame("world", "/omni2") == "world"  # one world for every vehicle
    assert tf.rotor_frame(0, "/omni2") == "omni2/rotor_1"
