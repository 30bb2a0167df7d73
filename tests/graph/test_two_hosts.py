"""The offboard/onboard split across two hosts, emulated by two network namespaces joined by veth.

* omni_bringup.netns: the pair is made (lo, veth, multicast route), removed on exit also when
  the body raises or the set-up fails half-way, and refused with a reason when not root or
  when ``ip`` is missing;
* graph: mocap_bridge, trajectory and the two controllers on the "offboard host", rate_loop and
  plant on the "vehicle host", hover flown in lockstep; the hover error bound, every topic at its
  nominal rate on each host (the crossing ones included), samples counted on the link, the
  flight identical to the one-host flight (lockstep: the split changes the transport, not a
  single number), and both namespaces and the veth gone afterwards -- also when a node dies.

Skipped only when network namespaces cannot be made here (not root, or `ip netns add` refused).
About 25 s in all (two 2 s lockstep flights and start-up).
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from omni_bringup import netns
from omni_ros import topics

REASON = netns.unavailable_reason()
needs_netns = pytest.mark.skipif(REASON is not None, reason=f"two-host test needs network namespaces: {REASON}")

HOVER_S = 2.0


def _link_exists(interface: str) -> bool:
    return subprocess.run(["ip", "link", "show", "dev", interface], capture_output=True).returncode == 0


# -- the namespace pair ---------------------------------------------------------------------------
@needs_netns
def test_pair_is_connected_and_removed_even_when_the_body_raises():
    pair = netns.NetnsPair()
    with pytest.raises(KeyError):
        with pair:
            assert all(pair.exists().values())
            for host in (pair.a, pair.b):
                routes = subprocess.run(host.exec_prefix() + ["ip", "route"], capture_output=True, text=True).stdout
                assert f"224.0.0.0/4 dev {host.interface}" in routes, routes
                lo = subprocess.run(host.exec_prefix() + ["ip", "link", "show", "lo"], capture_output=True,
                                    text=True).stdout
                assert "UP" in lo, lo
            # The two ends reach each other over the link (UDP datagram a -> b).
            receiver = subprocess.Popen(pair.b.exec_prefix() + [
                sys.executable, "-c", "import socket; s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); "
                f"s.bind(('{pair.b.address}', 47001)); s.settimeout(5); print(s.recvfrom(64)[0].decode())"],
                stdout=subprocess.PIPE, text=True)
            import time

            for _ in range(50):
                subprocess.run(pair.a.exec_prefix() + [
                    sys.executable, "-c", "import socket; socket.socket(socket.AF_INET, socket.SOCK_DGRAM)"
                    f".sendto(b'over the veth', ('{pair.b.address}', 47001))"], check=True)
                if receiver.poll() is not None:
                    break
                time.sleep(0.1)
            assert receiver.communicate(timeout=10)[0].strip() == "over the veth"
            raise KeyError("the body fails")
    assert pair.exists() == {pair.a.namespace: False, pair.b.namespace: False}
    assert not _link_exists(pair.a.interface) and not _link_exists(pair.b.interface)


@needs_netns
def test_a_set_up_failing_half_way_leaves_nothing(monkeypatch):
    pair = netns.NetnsPair()
    real = netns.NetnsPair._ip

    def failing(self, *args, namespace=None):
        if args[:2] == ("route", "add"):
            raise netns.NetnsError("route add refused (injected)")
        return real(self, *args, namespace=namespace)

    monkeypatch.setattr(netns.NetnsPair, "_ip", failing)
    with pytest.raises(netns.NetnsError, match="injected"):
        with pair:
            pass  # never reached
    assert not any(pair.exists().values())
    assert not _link_exists(pair.a.interface)


@needs_netns
def test_leftovers_of_a_killed_run_are_removed_and_live_ones_kept():
    dead = subprocess.Popen(["true"])
    dead.wait()  # a PID that no longer runs
    stale, live = f"{netns.PREFIX}-{dead.pid}-dead00-a", f"{netns.PREFIX}-{netns.os.getpid()}-live00-a"
    try:
        for name in (stale, live):
            subprocess.run(["ip", "netns", "add", name], check=True)
        removed = netns.remove_stale()
        assert stale in removed and live not in removed
        assert live in netns.list_namespaces() and stale not in netns.list_namespaces()
    finally:
        for name in (stale, live):
            subprocess.run(["ip", "netns", "del", name], capture_output=True)


def test_refuses_clearly_when_not_root(monkeypatch):
    monkeypatch.setattr(netns.os, "geteuid", lambda: 1000)
    with pytest.raises(netns.NetnsUnavailable, match="need root.*uid 1000"):
        netns.NetnsPair().create()
    assert "root" in netns.unavailable_reason()


def test_refuses_clearly_when_ip_is_missing(monkeypatch):
    monkeypatch.setattr(netns.os, "geteuid", lambda: 0)
    monkeypatch.setattr(netns.shutil, "which", lambda name: None)
    monkeypatch.setattr(netns.os, "access", lambda path, mode: False)
    with pytest.raises(netns.NetnsUnavailable, match="`ip` command.*iproute2"):
        netns.NetnsPair().create()
    assert "iproute2" in netns.unavailable_reason()


# -- the graph across the two hosts ----------------------------------------------------------------
@pytest.fixture(scope="module")
def flight():
    from omni_bringup.two_hosts import fly_two_hosts

    netns.remove_stale()  # leftovers of a run killed with SIGKILL (no clean-up possible there)
    return fly_two_hosts("hover", duration_s=HOVER_S, time_mode="lockstep", timeout_s=90.0)


@needs_netns
@pytest.mark.graph
def test_hover_flies_with_the_offboard_nodes_on_another_host(flight):
    s = flight
    assert s["node_exits"] is None, s["node_exits"]
    vehicle, offboard = s["vehicle"], s["offboard"]
    assert "error" not in vehicle and "error" not in offboard, (vehicle.get("error"), offboard.get("error"))
    assert vehicle["reached_end"] and offboard["reached_end"], (vehicle["sim_time_s"], offboard["sim_time_s"])
    f = vehicle["flight"]
    assert f["samples"] >= 0.9 * HOVER_S * topics.MOCAP_RATE_HZ
    # Paper profile (noise, 39 ms latency, efficacy loss compensated): millimetres, as on one host.
    assert f["rmse_position_m"] < 0.005, f
    assert f["max_position_error_m"] < 0.01, f
    assert f["rmse_attitude_rad"] < np.radians(0.5), f
    r = vehicle["rate_loop"]
    assert r["ticks"] >= 0.95 * HOVER_S * topics.RATE_LOOP_HZ and r["rejected_inputs"] == 0 and not r["safe_hold"], r


@needs_netns
@pytest.mark.graph
def test_every_topic_runs_at_its_rate_on_each_host_and_crosses_the_link(flight):
    from omni_bringup.two_hosts import CROSSING, OFFBOARD_WATCH, VEHICLE_WATCH

    for side, watched in (("offboard", OFFBOARD_WATCH), ("vehicle", VEHICLE_WATCH)):
        rates = flight[side]["rates"]
        assert set(rates) == set(watched), (side, sorted(rates))
        off = {name: r for name, r in rates.items() if not r["within_5_percent"]}
        assert not off, (side, off, flight[side]["received"], flight[side]["gaps"])
        for name in CROSSING[side]:  # received from the other host: transport latency measured too
            assert flight[side]["latency_ms"][name]["n"] >= 0.9 * topics.topic(name).rate_hz * HOVER_S, (side, name)
    # Every crossing sample is at least one datagram on the veth (UDP only; no shared memory):
    # vehicle -> offboard mocap/pose, /clock, rate_loop/status; offboard -> vehicle the commands.
    to_offboard = sum(topics.topic(n).rate_hz for n in CROSSING["offboard"]) * HOVER_S
    to_vehicle = sum(topics.topic(n).rate_hz for n in CROSSING["vehicle"]) * HOVER_S
    link = flight["link"]  # counters of the offboard end
    assert link["rx_packets"] >= 0.9 * to_offboard and link["tx_packets"] >= 0.9 * to_vehicle, link
    assert link["rx_bytes"] >= 100 * to_offboard and link["tx_bytes"] >= 50 * to_vehicle, link


@needs_netns
@pytest.mark.graph
def test_lockstep_across_hosts_flies_exactly_the_one_host_flight(flight):
    from omni_bringup.cmd_fly import fly

    one = fly("hover", duration_s=HOVER_S, timeout_s=90, keep=("sim/ground_truth",),
              watch=("sim/ground_truth",))
    assert one["node_exits"] is None, one["node_exits"]
    two = flight["vehicle"]["flight"]
    for key in ("samples", "rmse_position_m", "max_position_error_m", "rmse_attitude_rad", "max_attitude_error_rad"):
        assert two[key] == pytest.approx(one[key], rel=1e-12, abs=0.0), (key, two[key], one[key])


@needs_netns
@pytest.mark.graph
def test_namespaces_and_link_are_gone_after_the_flight(flight):
    assert flight["namespaces_left"] == []
    present = netns.list_namespaces()
    for host in flight["hosts"].values():
        assert host["namespace"] not in present
        assert not _link_exists(host["interface"])


@needs_netns
@pytest.mark.graph
def test_a_node_dying_on_one_host_is_reported_and_the_namespaces_still_go():
    from omni_bringup.two_hosts import fly_two_hosts

    before = set(netns.list_namespaces())
    # A value out of range makes the node refuse to start (exit with the key and the range).
    with pytest.raises(RuntimeError, match="offboard host.*position_controller") as error:
        fly_two_hosts("hover", duration_s=HOVER_S, overrides={"position_controller": {"tau_pos_s": -1.0}},
                      timeout_s=60.0)
    assert "tau_pos_s" in str(error.value), str(error.value)
    assert set(netns.list_namespaces()) <= before
