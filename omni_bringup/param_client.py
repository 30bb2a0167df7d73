"""Talk to a running node's standard parameter services (rcl_interfaces/srv): list, get, describe, set.

What `omni param` and the graph tests use; the same services `ros2 param` calls.
"""

from __future__ import annotations

import time
from typing import Any

PARAMETER_TYPES = {1: "bool", 2: "integer", 3: "double", 4: "string", 5: "byte_array", 6: "bool_array",
                   7: "integer_array", 8: "double_array", 9: "string_array"}


def value_of(pv: Any) -> Any:
    """rcl_interfaces/ParameterValue -> Python value."""
    return {
        1: lambda: pv.bool_value, 2: lambda: pv.integer_value, 3: lambda: pv.double_value,
        4: lambda: pv.string_value, 5: lambda: list(pv.byte_array_value), 6: lambda: list(pv.bool_array_value),
        7: lambda: list(pv.integer_array_value), 8: lambda: list(pv.double_array_value),
        9: lambda: list(pv.string_array_value),
    }.get(pv.type, lambda: None)()


def to_parameter_value(value: Any, type_id: int) -> Any:
    """A Python value as a ParameterValue of the declared type (an int for a double becomes a float)."""
    from rcl_interfaces.msg import ParameterValue

    pv = ParameterValue()
    pv.type = type_id
    kind = PARAMETER_TYPES.get(type_id, "")
    try:
        if kind == "bool":
            if not isinstance(value, bool):
                raise TypeError
            pv.bool_value = value
        elif kind == "integer":
            if isinstance(value, bool) or not isinstance(value, int):
                raise TypeError
            pv.integer_value = value
        elif kind == "double":
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise TypeError
            pv.double_value = float(value)
        elif kind == "string":
            pv.string_value = str(value)
        elif kind == "bool_array":
            pv.bool_array_value = [bool(v) for v in value]
        elif kind == "integer_array":
            pv.integer_array_value = [int(v) for v in value]
        elif kind == "double_array":
            pv.double_array_value = [float(v) for v in value]
        elif kind == "string_array":
            pv.string_array_value = [str(v) for v in value]
        else:
            raise TypeError
    except (TypeError, ValueError):
        raise ValueError(f"value {value!r} does not fit the parameter's type ({kind or type_id})") from None
    return pv


class ParamClient:
    """Parameter service client for nodes in one namespace (own context, so it can live beside others)."""

    def __init__(self, namespace: str = "/omni", domain_id: int | None = None, timeout_s: float = 5.0) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.node import Node

        self.namespace = "/" + namespace.strip("/") if namespace.strip("/") else ""
        self.timeout_s = timeout_s
        self.context = Context()
        kwargs = {} if domain_id is None else {"domain_id": int(domain_id)}
        rclpy.init(context=self.context, **kwargs)
        from rclpy.executors import SingleThreadedExecutor

        self.node = Node("omni_param_client", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._clients: dict[tuple[str, str], Any] = {}

    def close(self) -> None:
        import rclpy

        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def __enter__(self) -> "ParamClient":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # -- nodes ---------------------------------------------------------------------------
    def full_name(self, node: str) -> str:
        return node if node.startswith("/") else f"{self.namespace}/{node}"

    def nodes(self) -> list[str]:
        names = [f"{ns.rstrip('/')}/{n}" for n, ns in self.node.get_node_names_and_namespaces()]
        return sorted(n for n in names if not n.endswith("/omni_param_client"))

    def wait_for_node(self, node: str, timeout_s: float | None = None) -> bool:
        target = self.full_name(node)
        deadline = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        while time.monotonic() < deadline:
            if target in self.nodes():
                return True
            time.sleep(0.1)
        return False

    def require_node(self, node: str) -> str:
        if not self.wait_for_node(node):
            ours = [n for n in self.nodes() if n.startswith(self.namespace + "/")] or self.nodes()
            raise ValueError(f"unknown node {self.full_name(node)}; running: {', '.join(ours) or '(none found)'}")
        return self.full_name(node)

    # -- services --------------------------------------------------------------------------
    def _call(self, node: str, service: str, srv_type: Any, request: Any) -> Any:
        key = (node, service)
        if key not in self._clients:
            self._clients[key] = self.node.create_client(srv_type, f"{node}/{service}")
        client = self._clients[key]
        if not client.wait_for_service(timeout_sec=self.timeout_s):
            raise ValueError(f"node {node} does not answer {service}")
        future = client.call_async(request)
        self.executor.spin_until_future_complete(future, timeout_sec=self.timeout_s)
        if not future.done() or future.result() is None:
            raise ValueError(f"{node}/{service}: no answer within {self.timeout_s:.0f} s")
        return future.result()

    def call(self, node: str, service: str, srv_type: Any, request: Any) -> Any:
        """Call ``service`` of ``node`` (its private name, e.g. the plant's ``inject_fault``); the answer."""
        return self._call(self.require_node(node), service, srv_type, request)

    def list(self, node: str) -> list[str]:
        from rcl_interfaces.srv import ListParameters

        node = self.require_node(node)
        return sorted(self._call(node, "list_parameters", ListParameters, ListParameters.Request()).result.names)

    def describe(self, node: str, names: list[str]) -> list[Any]:
        from rcl_interfaces.srv import DescribeParameters

        node = self.require_node(node)
        return list(self._call(node, "describe_parameters", DescribeParameters,
                               DescribeParameters.Request(names=names)).descriptors)

    def get(self, node: str, names: list[str]) -> dict[str, Any]:
        from rcl_interfaces.srv import GetParameters

        node = self.require_node(node)
        self._check_names(node, names)
        values = self._call(node, "get_parameters", GetParameters, GetParameters.Request(names=names)).values
        return {n: value_of(v) for n, v in zip(names, values)}

    def _check_names(self, node: str, names: list[str]) -> None:
        known = self.list(node)
        unknown = [n for n in names if n not in known]
        if unknown:
            raise ValueError(f"node {node} has no parameter {', '.join(unknown)}; valid: {', '.join(known)}")

    def set(self, node: str, name: str, value: Any) -> tuple[bool, str]:
        """Set one parameter; returns (successful, reason)."""
        from rcl_interfaces.msg import Parameter
        from rcl_interfaces.srv import SetParameters

        node = self.require_node(node)
        self._check_names(node, [name])
        descriptor = self.describe(node, [name])[0]
        pv = to_parameter_value(value, descriptor.type)
        result = self._call(node, "set_parameters", SetParameters,
                            SetParameters.Request(parameters=[Parameter(name=name, value=pv)])).results[0]
        return bool(result.successful), str(result.reason)
