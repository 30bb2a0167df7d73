"""Topics of the MAVLink bridge (telemetry out, commands in) -- now part of the one table.

The entries live in :data:`omni_ros.topics.LINK_TOPICS` (merged there, so docs/topics.md lists
them); this module keeps the names the bridge node imports: :data:`LINK_TOPICS`, :func:`topic` and
:func:`qos`, which know the graph's topics too.
"""

from __future__ import annotations

from omni_ros import topics as graph_topics
from omni_ros.topics import LINK_TOPICS, Topic  # noqa: F401 -- re-exported

__all__ = ["LINK_TOPICS", "Topic", "topic", "qos"]


def topic(name: str) -> Topic:
    """Spec of a graph or link topic; an unknown name lists the valid ones."""
    return graph_topics.topic(name)


def qos(name: str, lockstep: bool = False):
    """QoS as :func:`omni_ros.topics.qos` (link topics are always realtime: volatile, depth 10)."""
    return graph_topics.qos(name, lockstep)
