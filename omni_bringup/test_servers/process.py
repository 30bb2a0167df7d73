"""A motion-capture test server in a child process, for the tests of clients that block Python.

The ``motioncapture`` wheel (1.1) keeps Python's GIL while its ``connect`` waits for the
server's replies (NatNet's NAT_SERVERINFO, QTM's protocol handshake), so a test server
running as a thread of the client's process could never answer and both would hang.  The
servers of this package (qtm, natnet, vrpn) therefore run in a spawned
child; this class starts one, fetches what it has sent, and stops it.

The child's side is a function ``serve(*args, conn)`` that answers on the pipe ``conn``:
first ``("started", port, t0)`` or ``("error", message)``, then, for each request
``"sent"`` or ``"stop"``, a tuple with the values of :attr:`ChildServer.fields` (after
``"stop"`` it returns).
"""

from __future__ import annotations

from typing import Any, Callable


class ChildServer:
    """Start ``serve(*args, conn)`` in a spawned child; ``snapshot()`` / ``stop()`` read its state.

    Subclasses name the state in :attr:`fields` (attribute name -> the empty value before the
    first snapshot); ``port`` and ``t0`` come from the child's start-up message.
    """

    fields: dict[str, Callable[[], Any]] = {"sent": list, "errors": list}
    start_timeout_s = 20.0

    def __init__(self, serve: Callable[..., None], args: tuple, name: str) -> None:
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")  # no fork of a process that may hold ROS / C++ threads
        self._conn, child = ctx.Pipe()
        self._process = ctx.Process(target=serve, args=(*args, child), daemon=True, name=name)
        self._process.start()
        if not self._conn.poll(self.start_timeout_s):
            self._process.kill()
            raise RuntimeError(f"{name} process did not start within {self.start_timeout_s:g} s")
        reply = self._conn.recv()
        if reply[0] == "error":
            self._process.join(5.0)
            raise OSError(reply[1])
        _, self.port, self.t0 = reply
        for attribute, empty in self.fields.items():
            setattr(self, attribute, empty())

    def _collect(self, request: str) -> None:
        self._conn.send(request)
        for attribute, value in zip(self.fields, self._conn.recv()):
            setattr(self, attribute, value)

    def snapshot(self) -> list:
        """The frames sent so far (the last 2000); refreshes the other fields too."""
        self._collect("sent")
        return self.sent

    def stop(self) -> None:
        if not self._process.is_alive():
            return
        try:
            self._collect("stop")
        except (EOFError, OSError):
            pass
        self._process.join(5.0)
        if self._process.is_alive():
            self._process.kill()

    def __enter__(self) -> "ChildServer":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
