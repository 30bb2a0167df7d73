"""The vehicle's frames on /tf and /tf_static, as RViz, Foxglove and tf2 expect them.

* ``world -> base_link``: the estimate (mocap_bridge, with each ``state/odometry``);
* ``world -> base_link_truth``: the simulated ground truth (plant, sim only), a frame of its
  own so that a viewer shows estimate and truth side by side;
* ``base_link -> rotor_<i>`` on /tf_static: each rotor at its position, its z axis along the
  disk normal n_i (positive thrust direction, eq. 4), i = 1..N as in the rotor arrays.

Frame names for a vehicle in namespace ``/omni2`` are prefixed (``omni2/base_link``) so that two
vehicles share one /tf tree; the default namespace ``/omni`` keeps the bare names.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from omni_ros import topics
from omni_model.rotation import quat_to_ros

TF_TOPIC = topics.TF_TOPIC
TF_STATIC_TOPIC = topics.TF_STATIC_TOPIC
TRUTH_FRAME_SUFFIX = "_truth"
tf_qos = topics.tf_qos


def frame(name: str, namespace: str = topics.DEFAULT_NAMESPACE) -> str:
    """``name`` in the vehicle's namespace: bare for the default namespace, else ``ns/name``."""
    ns = namespace.strip("/")
    if name == topics.WORLD_FRAME or not ns or "/" + ns == topics.DEFAULT_NAMESPACE:
        return name
    return f"{ns}/{name}"


def rotor_frame(index: int, namespace: str = topics.DEFAULT_NAMESPACE) -> str:
    """Frame of rotor ``index`` (0-based) -- ``rotor_1`` .. ``rotor_N``."""
    return frame(f"rotor_{index + 1}", namespace)


def quat_z_to(normal: np.ndarray) -> np.ndarray:
    """The (w, x, y, z) rotation taking the z axis onto the unit vector ``normal`` (shortest arc)."""
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    z = np.array([0.0, 0.0, 1.0])
    cos = float(np.dot(z, n))
    if cos < -1.0 + 1e-12:  # opposite: half a turn about x
        return np.array([0.0, 1.0, 0.0, 0.0])
    axis = np.cross(z, n)
    q = np.array([1.0 + cos, *axis])
    return q / np.linalg.norm(q)


def transform(stamp: Any, parent: str, child: str, position_m: Sequence[float], quaternion_wxyz: Sequence[float]):
    """A geometry_msgs/TransformStamped ``parent -> child`` (``child``'s pose in ``parent``)."""
    from geometry_msgs.msg import TransformStamped

    t = TransformStamped()
    t.header.stamp = stamp
    t.header.frame_id = parent
    t.child_frame_id = child
    t.transform.translation.x, t.transform.translation.y, t.transform.translation.z = (float(v) for v in position_m)
    r = t.transform.rotation
    r.x, r.y, r.z, r.w = quat_to_ros(np.asarray(quaternion_wxyz, dtype=float))
    return t


def rotor_transforms(stamp: Any, positions_m: np.ndarray, normals: np.ndarray,
                     namespace: str = topics.DEFAULT_NAMESPACE) -> list:
    """The static ``base_link -> rotor_i`` transforms of a geometry."""
    body = frame(topics.BODY_FRAME, namespace)
    return [transform(stamp, body, rotor_frame(i, namespace), p, quat_z_to(n))
            for i, (p, n) in enumerate(zip(np.asarray(positions_m), np.asarray(normals)))]


def truth_frame(namespace: str = topics.DEFAULT_NAMESPACE) -> str:
    """The simulated ground truth's body frame (``base_link_truth``), apart from the estimate's."""
    return frame(topics.BODY_FRAME + TRUTH_FRAME_SUFFIX, namespace)


class TfBroadcaster:
    """Publishes TFMessages on /tf (and once, latched, on /tf_static) for one node."""

    def __init__(self, node: Any) -> None:
        from tf2_msgs.msg import TFMessage

        self._message = TFMessage
        self._node = node
        self.publisher = node.create_publisher(TFMessage, TF_TOPIC, tf_qos(static=False))
        self._static = None

    def message(self, transforms: list) -> Any:
        return self._message(transforms=transforms)

    def send(self, transforms: list) -> None:
        self.publisher.publish(self.message(transforms))

    def send_static(self, transforms: list) -> None:
        if self._static is None:
            self._static = self._node.create_publisher(self._message, TF_STATIC_TOPIC, tf_qos(static=True))
        self._static.publish(self._message(transforms=transforms))
