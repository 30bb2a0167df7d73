#!/usr/bin/env python3
"""Print the [build-system].requires of a pyproject.toml, one requirement a line.

The Makefile builds omni_msgs without pip's build isolation (faster, incremental, and against
the same ros-jazzy wheels the stack runs with), so it must first install omni_msgs' build
requirements into the venv; reading them from omni_msgs/pyproject.toml keeps one list.

Usage: .venv/bin/python tools/build_requires.py omni_msgs/pyproject.toml > requirements.txt
"""

import sys
import tomllib


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print("usage: build_requires.py PYPROJECT", file=sys.stderr)
        return 2
    with open(argv[1], "rb") as fh:
        requires = tomllib.load(fh).get("build-system", {}).get("requires", [])
    for req in requires:
        print(req)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
