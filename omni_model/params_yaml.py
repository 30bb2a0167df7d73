"""Reading a node's section of a ``--params-file`` YAML the way rcl matches it.

A params file keys each section by a node name pattern: ``/**`` (every node), ``/**/plant``
(a node named ``plant`` in any namespace), ``/omni/plant`` (one fully qualified name), or a bare
``plant``, which rcl matches only in the root namespace.  The shipped files use the
``/**/<node>`` form so that ``ros2 run ... --ros-args -r __ns:=/omni --params-file F`` applies
them; ROS-free readers (``omni sim``, the plant and observer loaders) find the same section here.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from omni_model.params import ParameterError


def load_document(path: str | Path, what: str = "params file") -> dict:
    """The YAML mapping of ``path``; ParameterError naming the file if missing or malformed."""
    path = Path(path)
    try:
        document = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ParameterError(f"{what} {path} does not exist") from None
    except IsADirectoryError:
        raise ParameterError(f"{what} {path} is a directory, not a YAML file") from None
    except yaml.YAMLError as error:
        first = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise ParameterError(f"{what} {path} is not valid YAML: {first}") from None
    if not isinstance(document, dict):
        raise ParameterError(f"{what} {path}: expected a mapping of node names, got {type(document).__name__}")
    return document


def node_key_matches(key: Any, node: str) -> bool:
    """True if a params-file section key applies to a node named ``node`` in some namespace."""
    key = str(key)
    return key in (node, "/**", f"/**/{node}") or (key.startswith("/") and key.rsplit("/", 1)[-1] == node)


def node_section(document: dict, node: str, path: str | Path = "params file") -> dict:
    """The merged ``ros__parameters`` of every section of ``document`` that applies to ``node``.

    Sections are merged in file order, nested mappings key by key and later values winning, as
    rcl does with the flattened ``a.b.c`` names; ParameterError if none applies or one is not a
    mapping.
    """
    merged: dict = {}
    found = False
    for key, section in document.items():
        if not node_key_matches(key, node):
            continue
        params = (section or {}).get("ros__parameters") if isinstance(section, dict) else None
        if not isinstance(params, dict):
            raise ParameterError(f"{path}: section '{key}' has no ros__parameters mapping")
        _merge_into(merged, params)
        found = True
    if not found:
        raise ParameterError(f"{path}: no section for node '{node}' (keys: {', '.join(map(str, document)) or 'none'})")
    return merged


def _merge_into(target: dict, source: dict) -> None:
    for key, value in source.items():
        if isinstance(value, dict) and isinstance(target.get(key), dict):
            _merge_into(target[key], value)
        else:
            target[key] = value


def flatten(mapping: dict, prefix: str = "") -> dict[str, Any]:
    """Nested ``ros__parameters`` -> the flat names rcl declares (``geometric.k_p``)."""
    flat: dict[str, Any] = {}
    for key, value in mapping.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def node_values(documents: list[tuple[str | Path, dict]], node: str) -> dict[str, Any]:
    """The flat parameter values ``node`` gets from these params files, later files winning (rcl's
    order for repeated ``--params-file``); files with no section for it add nothing."""
    values: dict[str, Any] = {}
    for path, document in documents:
        if any(node_key_matches(key, node) for key in document):
            values.update(flatten(node_section(document, node, path)))
    return values


def node_specific_values(document: dict, node: str, path: str | Path = "params file") -> dict[str, Any]:
    """The flat values of the sections meant for ``node`` by name (``/**/plant``, ``/omni/plant``),
    not those for every node (``/**``): what a vehicle file sets for one node only."""
    own = {key: section for key, section in document.items() if str(key) != "/**" and node_key_matches(key, node)}
    return flatten(node_section(own, node, path)) if own else {}
