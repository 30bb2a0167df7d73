"""Checks of command-line values that every ``omni`` subcommand shares, made before any work starts.

Each raises ValueError (or is an argparse ``type=``, whose error argparse reports) naming the
value and what is allowed, so that a mistake costs one line and no computation: an output
path in a missing directory is refused before a 20 s optimisation, not after it.
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path


def check_output_file(text: str, option: str) -> str:
    """``text`` if a file can be written there (its directory exists and is writable)."""
    path = Path(text)
    if path.is_dir():
        raise ValueError(f"{option} {text}: is a directory; give a file name")
    directory = path.parent if str(path.parent) else Path(".")
    if not directory.is_dir():
        raise ValueError(f"{option} {text}: directory {directory} does not exist")
    if not os.access(directory, os.W_OK):
        raise ValueError(f"{option} {text}: directory {directory} is not writable")
    return text


def output_file(text: str) -> str:
    """argparse type of an output file option (``--plot``, ``--output``, ``--out``)."""
    try:
        return check_output_file(text, "file")
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error).removeprefix("file ")) from None


def positive_seconds(text: str) -> float:
    """argparse type of a duration: a finite number of seconds > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not math.isfinite(value) or value <= 0.0:
        raise argparse.ArgumentTypeError(f"{text} s: a duration must be a finite number of seconds > 0")
    return value


def parse_value(text: str) -> object:
    """A parameter value typed on the command line: an int, a float (``5e-1``, ``1e9``, ``nan``
    included, which YAML 1.1 would read as strings), else YAML (true/false, [lists], strings)."""
    import yaml

    stripped = text.strip()
    for convert in (int, float):
        try:
            return convert(stripped)
        except ValueError:
            pass
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        raise ValueError(f"{text!r} is not a value (a number, true/false, a string or a [list])") from None


def check_ros_args(args: list[str]) -> None:
    """The ``-p NAME:=VALUE`` items after ``--ros-args``, checked as rcl will parse them (rcl's own
    failure is an exception at rclpy.init, a traceback far from the mistake)."""
    if "--ros-args" not in args:
        return
    ros = args[args.index("--ros-args") + 1:]
    for i, arg in enumerate(ros):
        if arg in ("-p", "--param"):
            item = ros[i + 1] if i + 1 < len(ros) else ""
            name, sep, _ = item.partition(":=")
            if not sep or not name or not all(part.replace("_", "a").isalnum() for part in name.split(".")):
                raise ValueError(f"--ros-args {arg} {item!r}: expected NAME:=VALUE, e.g. -p tau_pos_s:=0.4")
        elif arg in ("-r", "--remap"):
            item = ros[i + 1] if i + 1 < len(ros) else ""
            if ":=" not in item:
                raise ValueError(f"--ros-args {arg} {item!r}: expected FROM:=TO, e.g. -r __ns:=/omni")
        elif arg == "--params-file":
            item = ros[i + 1] if i + 1 < len(ros) else ""
            if not Path(item).is_file():
                raise ValueError(f"--ros-args --params-file {item!r}: no such file")


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (exit 2): the error and where the usage is."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (usage: {self.prog} --help)\n")
