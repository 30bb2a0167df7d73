"""Two emulated hosts on one machine: a pair of Linux network namespaces joined by a veth pair.

Used by the two-host graph test (tests/graph/test_two_hosts.py) to run the offboard nodes on one
"computer" and the vehicle side on another, with every DDS packet between them crossing a real
(virtual) Ethernet link instead of loopback or shared memory.

What :class:`NetnsPair` sets up (names unique per run, so parallel runs and leftovers of a
killed run never collide)::

    netns <prefix>-a (offboard host)            netns <prefix>-b (vehicle host)
      lo up                                       lo up
      <veth>a 10.R.S.1/30 up  <---- veth ---->    <veth>b 10.R.S.2/30 up
      route 224.0.0.0/4 dev <veth>a               route 224.0.0.0/4 dev <veth>b

Fast DDS discovers its peers by multicast (SPDP, 239.255.0.1): without the multicast route a
namespace with no default route has nowhere to send it.  Nothing leaves the two namespaces --
the veth pair is their only link and neither end is in the machine's own namespace.

The context manager always deletes both namespaces (which also destroys the veth pair), also
when set-up fails half-way or the body raises.  It refuses with :class:`NetnsUnavailable`
(a clear reason) when not root, when ``ip`` is missing, or when the kernel/container does not
permit ``ip netns add``.  ``tc netem`` is not available on these machines, so the link has no
emulated delay or loss: it is what two computers on one switch would see.
"""

from __future__ import annotations

import os
import random
import shutil
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

NETNS_DIR = Path("/run/netns")  # where `ip netns add` mounts the named namespaces
PREFIX = "omni2h"


class NetnsUnavailable(RuntimeError):
    """Network namespaces cannot be made here (not root, no `ip`, or not permitted)."""


class NetnsError(RuntimeError):
    """An `ip` command failed while setting up the namespaces (the message has its stderr)."""


def _ip_binary() -> str:
    path = shutil.which("ip") or next((p for p in ("/usr/sbin/ip", "/sbin/ip", "/usr/bin/ip") if os.access(p, os.X_OK)),
                                      None)
    if path is None:
        raise NetnsUnavailable("the `ip` command (iproute2) is not installed: apt-get install iproute2")
    return path


def unavailable_reason() -> str | None:
    """Why :class:`NetnsPair` cannot work here, or None if it can (checked by making one namespace)."""
    if os.geteuid() != 0:
        return f"network namespaces need root (running as uid {os.geteuid()})"
    try:
        ip = _ip_binary()
    except NetnsUnavailable as error:
        return str(error)
    probe = f"{PREFIX}-probe-{os.getpid()}-{random.randrange(16**6):06x}"
    made = subprocess.run([ip, "netns", "add", probe], capture_output=True, text=True)
    if made.returncode != 0:
        return f"`ip netns add` is not permitted here: {made.stderr.strip() or made.returncode}"
    subprocess.run([ip, "netns", "del", probe], capture_output=True, text=True)
    return None


def list_namespaces(prefix: str = PREFIX) -> list[str]:
    """Named network namespaces whose name starts with ``prefix`` (``ip netns list``)."""
    try:
        ip = _ip_binary()
    except NetnsUnavailable:
        return []
    out = subprocess.run([ip, "netns", "list"], capture_output=True, text=True).stdout
    names = [line.split()[0] for line in out.splitlines() if line.strip()]
    return [n for n in names if n.startswith(prefix)]


def remove_stale(prefix: str = PREFIX) -> list[str]:
    """Delete ``<prefix>-<pid>-...`` namespaces whose creating process is gone (a run killed by
    SIGKILL cannot clean up after itself); returns the names deleted."""
    removed = []
    for name in list_namespaces(prefix):
        parts = name[len(prefix):].split("-")
        if len(parts) < 2 or not parts[1].isdigit() or Path(f"/proc/{parts[1]}").exists():
            continue
        if subprocess.run([_ip_binary(), "netns", "del", name], capture_output=True).returncode == 0:
            removed.append(name)
    return removed


@dataclass
class Host:
    """One end: its namespace, its veth interface and address."""

    namespace: str
    interface: str
    address: str  # without prefix length

    def exec_prefix(self) -> list[str]:
        """Argv prefix that runs a command in this host's namespace.

        ``ip netns exec`` execs the command in place (same PID, environment inherited), so a
        supervisor's signals and ``PR_SET_PDEATHSIG`` reach the command itself.
        """
        return [_ip_binary(), "netns", "exec", self.namespace]

    def link_counters(self) -> dict[str, int]:
        """Bytes / packets through the veth end (``/sys/class/net/<if>/statistics`` in the namespace)."""
        argv = self.exec_prefix() + ["cat"] + [f"/sys/class/net/{self.interface}/statistics/{k}"
                                                for k in ("rx_bytes", "tx_bytes", "rx_packets", "tx_packets")]
        out = subprocess.run(argv, capture_output=True, text=True)
        if out.returncode != 0:
            raise NetnsError(f"reading the counters of {self.interface} in {self.namespace}: {out.stderr.strip()}")
        values = [int(v) for v in out.stdout.split()]
        return dict(zip(("rx_bytes", "tx_bytes", "rx_packets", "tx_packets"), values))


@dataclass
class NetnsPair:
    """Context manager: two namespaces ``a`` and ``b`` joined by a veth pair; removed on exit.

    >>> with NetnsPair() as pair:                       # doctest: +SKIP
    ...     subprocess.run(pair.a.exec_prefix() + ["ping", "-c1", pair.b.address])
    """

    tag: str = ""
    a: Host = field(init=False)
    b: Host = field(init=False)
    created: list[str] = field(init=False, default_factory=list)

    def __post_init__(self) -> None:
        # The creator's PID in the name: remove_stale() can tell leftovers of a killed run.
        suffix = self.tag or f"{os.getpid()}-{random.randrange(16**6):06x}"
        token = random.randrange(16**6)
        # Interface names are at most 15 bytes (IFNAMSIZ - 1): "o" + 6 hex + "a".
        subnet = random.randrange(1, 255), random.randrange(0, 64) * 4  # a /30 in 10.0.0.0/8
        self.a = Host(f"{PREFIX}-{suffix}-a", f"o{token:06x}a", f"10.{subnet[0]}.{subnet[1]}.1")
        self.b = Host(f"{PREFIX}-{suffix}-b", f"o{token:06x}b", f"10.{subnet[0]}.{subnet[1]}.2")

    # -- set-up and clean-up ------------------------------------------------------------------
    def _ip(self, *args: str, namespace: str | None = None) -> None:
        argv = [_ip_binary()] + (["-n", namespace] if namespace else []) + list(args)
        done = subprocess.run(argv, capture_output=True, text=True)
        if done.returncode != 0:
            raise NetnsError(f"`{' '.join(argv)}` failed ({done.returncode}): {done.stderr.strip()}")

    def create(self) -> "NetnsPair":
        if os.geteuid() != 0:
            raise NetnsUnavailable(f"network namespaces need root (running as uid {os.geteuid()})")
        _ip_binary()
        try:
            for host in (self.a, self.b):
                try:
                    self._ip("netns", "add", host.namespace)
                except NetnsError as error:
                    raise NetnsUnavailable(f"`ip netns add` is not permitted here: {error}") from None
                self.created.append(host.namespace)
            # Make the pair inside namespace a with its peer directly in b: neither end ever
            # exists in the machine's own namespace.
            self._ip("link", "add", self.a.interface, "type", "veth", "peer", "name", self.b.interface,
                     "netns", self.b.namespace, namespace=self.a.namespace)
            for host in (self.a, self.b):
                self._ip("link", "set", "lo", "up", namespace=host.namespace)
                self._ip("addr", "add", f"{host.address}/30", "dev", host.interface, namespace=host.namespace)
                self._ip("link", "set", host.interface, "up", namespace=host.namespace)
                # Fast DDS discovery is multicast: route it onto the link (no default route here).
                self._ip("route", "add", "224.0.0.0/4", "dev", host.interface, namespace=host.namespace)
        except BaseException:
            self.destroy()
            raise
        return self

    def destroy(self) -> list[str]:
        """Delete the namespaces made so far (the veth goes with them); returns any left behind."""
        left = []
        for name in reversed(self.created):
            for attempt in range(5):
                done = subprocess.run([_ip_binary(), "netns", "del", name], capture_output=True, text=True)
                if done.returncode == 0 or not (NETNS_DIR / name).exists():
                    break
                time.sleep(0.2)  # a process still starting inside may hold the mount briefly
            else:
                left.append(name)
        self.created = [n for n in self.created if n in left]
        return left

    def exists(self) -> dict[str, bool]:
        present = set(list_namespaces(PREFIX))
        return {self.a.namespace: self.a.namespace in present, self.b.namespace: self.b.namespace in present}

    def __enter__(self) -> "NetnsPair":
        return self.create()

    def __exit__(self, *exc: Any) -> None:
        left = self.destroy()
        if left and exc[0] is None:
            raise NetnsError(f"could not delete network namespaces {', '.join(left)}")
