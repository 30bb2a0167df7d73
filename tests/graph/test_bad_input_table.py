"""A newcomer's mistakes on the command line: each gets one line naming the value, exit 2, no traceback.

Each row runs the installed ``omni`` as a user would, in a scratch directory holding the broken
files the row needs.  The check is the same for every row: exit status 2, exactly one line on
stderr, that line names the offending value, and no Python traceback anywhere.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest
from child_process import interrupt_and_wait
import yaml

REPO = Path(__file__).resolve().parents[2]
OMNI = REPO / ".venv" / "bin" / "omni"

FLAT_GEOMETRY = {"name": "flat", "rotors": [
    {"position_m": p, "normal": [0, 0, 1], "handedness": h}
    for p, h in (([1, 0, 0], 1), ([0, 1, 0], -1), ([-1, 0, 0], 1), ([0, -1, 0], -1), ([0, 0, 1], 1), ([0, 0, -1], -1))]}
UNEQUAL_GEOMETRY = {"name": "unequal", "rotors": [
    {"position_m": p, "normal": n, "handedness": h}
    for p, n, h in (([0.2, 0, 0], [0, 1, 0], 1), ([0, 0.1, 0], [0, 0, 1], -1), ([-0.1, 0, 0], [0, 1, 1], 1),
                    ([0, -0.1, 0], [1, 0, 1], -1), ([0, 0, 0.1], [1, 0, 0], 1), ([0, 0, -0.1], [0, 1, 0], -1))]}


def _vehicle_with(tmp: Path, name: str, section: str, key: str, value) -> str:
    document = yaml.safe_load((REPO / "params" / "vehicle.yaml").read_text())
    document["/**"]["ros__parameters"]["vehicle"][section][key] = value
    (tmp / name).write_text(yaml.safe_dump(document))
    return name


def _bag(tmp: Path, name: str, topics: dict[str, str]) -> Path:
    """A real rosbag2 MCAP bag of a few messages per topic (rclpy-serialized)."""
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from omni_bringup import bag

    path = tmp / name
    with bag.BagWriter(path) as writer:
        for topic, type_name in topics.items():
            writer.add_topic(topic, type_name)
        for i in range(200):
            for topic, type_name in topics.items():
                msg = PoseStamped() if type_name.endswith("PoseStamped") else String(data="x" * 64)
                if isinstance(msg, PoseStamped):
                    msg.header.stamp.sec, msg.pose.position.x = i, float(i)
                writer.write(topic, serialize_message(msg), 1_000_000_000 + i * 5_000_000)
    return path


@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("bad_input")
    _vehicle_with(tmp, "heavy.yaml", "body", "mass_kg", "heavy")
    _vehicle_with(tmp, "two_fmax.yaml", "rotor", "f_max_N", [6.25, 7])
    (tmp / "malformed.yaml").write_text("rotors: [[1, 0, 0], [0, 1\nnormals: x\n")
    (tmp / "flat.yaml").write_text(yaml.safe_dump(FLAT_GEOMETRY))
    (tmp / "unequal.yaml").write_text(yaml.safe_dump(UNEQUAL_GEOMETRY))
    (tmp / "empty").mkdir()
    (tmp / "garbage.mcap").write_bytes(b"this is not a bag\n" * 10)
    full = _bag(tmp, "torn", {"/omni/mocap/pose": "geometry_msgs/msg/PoseStamped"})
    mcap = next(full.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])  # what a killed recorder leaves
    _bag(tmp, "chatter", {"/chatter": "std_msgs/msg/String"})
    return tmp


# (id, arguments, text the one line must contain)
ROWS = [
    ("sim-duration-inf", ["sim", "hover", "--duration", "inf"], "inf"),
    ("sim-duration-nan", ["sim", "hover", "--duration", "nan"], "nan"),
    ("sim-duration-zero", ["sim", "hover", "--duration", "0"], "0 s"),
    ("sim-duration-huge", ["sim", "hover", "--duration", "1e9"], "1e+09 s"),
    ("sim-count-zero", ["sim", "hover-attitudes", "--count", "0"], "--count 0"),
    ("sim-plot-missing-dir", ["sim", "hover", "--plot", "/missing/x.png"], "/missing/x.png"),
    ("optimize-output-missing-dir", ["design", "optimize", "--positions", "octahedron", "--output", "/missing/x.yaml"],
     "/missing/x.yaml"),
    ("vehicle-mass-not-a-number", ["design", "attainable", "--vehicle", "heavy.yaml"], "'heavy'"),
    ("vehicle-fmax-a-list", ["design", "attainable", "--vehicle", "two_fmax.yaml"], "[6.25, 7]"),
    ("geometry-malformed-yaml", ["design", "inradius", "--geometry", "malformed.yaml"], "malformed.yaml"),
    ("geometry-rank-3", ["design", "inradius", "--geometry", "flat.yaml"], "rank 3"),
    ("geometry-unequal-arms", ["design", "inradius", "--geometry", "unequal.yaml"], "0.1 to 0.2 m"),
    ("geometry-missing", ["design", "inradius", "--geometry", "nosuch.yaml"], "nosuch.yaml"),
    ("sim-p-graph-only", ["sim", "hover", "-p", "rate_loop.input.max_future_s=1"], "rate_loop.input.max_future_s"),
    ("sim-p-wrong-type", ["sim", "hover", "-p", "position_controller.tau_pos_s=abc"], "'abc'"),
    ("sim-p-out-of-range", ["sim", "hover", "-p", "rate_loop.allocator.epsilon=2"], "[0, 1]"),
    ("sim-params-missing", ["sim", "hover", "--params", "nosuch.yaml"], "nosuch.yaml"),
    ("launch-duration-and-end-time", ["launch", "--duration", "5", "--end-time", "3"], "--end-time 3"),
    ("launch-duration-nan", ["launch", "--duration", "nan"], "nan"),
    ("fly-foxglove-port", ["fly", "hover", "--foxglove", "70000"], "70000"),
    ("launch-p-unclosed-list", ["launch", "-p", "position_controller.tau_pos_s=[1,"], "'[1,'"),
    ("launch-p-wrong-type", ["launch", "-p", "position_controller.tau_pos_s=abc"], "'abc'"),
    ("launch-p-out-of-range", ["fly", "hover", "-p", "rate_loop.allocator.epsilon=2"], "[0, 1]"),
    ("launch-p-unknown-name", ["launch", "-p", "position_controller.tau_pos=0.3"], "'tau_pos'"),
    ("run-ros-args-garbage", ["run", "omni_position_ctrl", "position_controller", "--ros-args", "-p", "garbage"],
     "'garbage'"),
    ("replay-empty-dir", ["replay", "empty"], "empty"),
    ("plot-empty-dir", ["plot", "empty"], "empty"),
    ("plot-garbage-file", ["plot", "garbage.mcap"], "garbage.mcap"),
    ("plot-torn-bag", ["plot", "torn"], "--recover"),
    ("replay-torn-bag", ["replay", "torn", "--fast"], "--recover"),
    ("plot-bag-without-flight", ["plot", "chatter"], "/chatter"),
]


@pytest.mark.parametrize("args, needle", [r[1:] for r in ROWS], ids=[r[0] for r in ROWS])
def test_mistake_gets_one_line_naming_the_value_and_exit_2(scratch, args, needle):
    result = subprocess.run([str(OMNI), *args], cwd=scratch, capture_output=True, text=True, timeout=120)
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert "Traceback" not in result.stderr + result.stdout, result.stderr
    assert result.returncode == 2, (result.returncode, result.stderr)
    assert len(lines) == 1, lines
    assert needle in lines[0], lines[0]


def test_a_bag_without_a_flight_writes_no_figure(scratch):
    subprocess.run([str(OMNI), "plot", "chatter", "--out", "chatter.png"], cwd=scratch, capture_output=True, timeout=120)
    assert not (scratch / "chatter.png").exists()


@pytest.mark.graph
def test_param_set_reads_numbers_as_a_user_types_them(tmp_path):
    """``5e-1`` is a number (YAML 1.1 would read a string); ``1e9`` and ``nan`` are refused for
    their value with the range, not as 'does not fit the parameter's type'."""
    from omni_bringup.graph import free_domain_id

    domain = free_domain_id()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    node = subprocess.Popen([str(OMNI), "run", "omni_position_ctrl", "position_controller", "--ros-args",
                             "-r", "__ns:=/omni", "--params-file", str(REPO / "params" / "vehicle.yaml"),
                             "--params-file", str(REPO / "params" / "control.yaml")],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)

    def param(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([str(OMNI), "param", *args, "--domain-id", str(domain), "--timeout", "30"],
                              env=env, capture_output=True, text=True, timeout=90)

    try:
        applied = param("set", "position_controller", "tau_pos_s", "5e-1")
        assert applied.returncode == 0, applied.stderr
        got = param("get", "position_controller", "tau_pos_s")
        assert float(got.stdout.split("=")[1]) == 0.5
        for text in ("1e9", "nan"):
            refused = param("set", "position_controller", "tau_pos_s", text)
            assert refused.returncode == 1 and "type" not in refused.stderr, refused.stderr
            assert "range" in refused.stderr, refused.stderr
        assert float(param("get", "position_controller", "tau_pos_s").stdout.split("=")[1]) == 0.5  # kept
    finally:
        interrupt_and_wait(node)
