"""What `make install` leaves in .venv, and the ament-index helper it runs (tools/ament_register.py).

`ros2 run PKG EXE` resolves PKG through share/ament_index/resource_index/packages/PKG under a
prefix on AMENT_PREFIX_PATH and runs PREFIX/lib/PKG/EXE; these tests do that lookup with
ament_index_python, the library ros2cli itself uses.
"""

from __future__ import annotations

import ast
import importlib.util
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from xml.etree import ElementTree

REPO = Path(__file__).resolve().parents[3]
VENV = REPO / ".venv"
INDEX = VENV / "share" / "ament_index" / "resource_index" / "packages"

# The Python packages of the project: every omni_* folder with a manifest (omni_msgs is built by CMake).
PROJECT_PACKAGES = tuple(sorted(p.parent.name for p in REPO.glob("omni_*/package.xml") if p.parent.name != "omni_msgs"))


def _load_register_tool():
    spec = importlib.util.spec_from_file_location("ament_register", REPO / "tools" / "ament_register.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


ament_register = _load_register_tool()


def _scripts() -> dict[str, str]:
    with (REPO / "pyproject.toml").open("rb") as fh:
        return tomllib.load(fh)["project"]["scripts"]


# --- the installed environment ------------------------------------------------------------


def test_omni_console_script_is_installed_in_the_venv() -> None:
    omni = VENV / "bin" / "omni"
    assert omni.is_file() and os.access(omni, os.X_OK)
    # pip wrote it for the venv's interpreter, so it runs the editable project from this checkout.
    assert omni.read_text().splitlines()[0] == f"#!{VENV / 'bin' / 'python'}"


@pytest.mark.parametrize("pkg", PROJECT_PACKAGES + ("omni_msgs",))
def test_every_package_has_an_ament_index_marker(pkg: str) -> None:
    assert (INDEX / pkg).is_file()


@pytest.mark.parametrize("pkg", PROJECT_PACKAGES + ("omni_msgs",))
def test_ament_index_python_resolves_each_package_to_the_venv(pkg: str, monkeypatch) -> None:
    from ament_index_python.packages import get_package_prefix

    monkeypatch.setenv("AMENT_PREFIX_PATH", str(VENV))
    assert Path(get_package_prefix(pkg)).resolve() == VENV.resolve()


@pytest.mark.parametrize("script", sorted(_scripts()))
def test_each_console_script_is_a_ros2_run_executable(script: str) -> None:
    module, _ = ament_register.parse_entry_point(_scripts()[script])
    exe = VENV / "lib" / module.split(".")[0] / script
    assert exe.is_file() and os.access(exe, os.X_OK), f"ros2 run would not find {exe}"
    # The venv's interpreter, not `env python3`, which would pick whatever is first on PATH.
    assert exe.read_text().splitlines()[0] == f"#!{VENV.absolute() / 'bin' / 'python'}"


def test_omni_msgs_share_tree_has_definitions_and_type_hashes() -> None:
    """Bag writers need the .msg text and the RIHS01 type hash from share/omni_msgs/msg."""
    share = VENV / "share" / "omni_msgs" / "msg"
    for name in ("FullState", "RotorCommand", "RotorState", "RateLoopStatus", "FlightComputerStatus"):
        assert (share / f"{name}.msg").read_text() == (REPO / "omni_msgs" / "msg" / f"{name}.msg").read_text()
        assert "RIHS01_" in (share / f"{name}.json").read_text()


@pytest.mark.parametrize("pkg", PROJECT_PACKAGES)
def test_each_package_has_a_format3_manifest_naming_the_project_packages_it_imports(pkg: str) -> None:
    """`ros2 pkg xml PKG` prints share/PKG/package.xml; its dependencies are the real ones."""
    installed = VENV / "share" / pkg / "package.xml"
    assert installed.read_text() == (REPO / pkg / "package.xml").read_text()
    root = ElementTree.parse(installed).getroot()
    assert root.tag == "package" and root.get("format") == "3"
    assert root.findtext("name") == pkg
    for field in ("version", "description", "license"):
        assert (root.findtext(field) or "").strip(), f"{pkg}/package.xml has no {field}"
    declared = {e.text for tag in ("depend", "exec_depend", "build_depend") for e in root.iter(tag)}
    imported = set()  # top-level modules the package's code imports
    for source in (REPO / pkg).rglob("*.py"):
        for node in ast.walk(ast.parse(source.read_text(), str(source))):
            if isinstance(node, ast.Import):
                imported.update(a.name.split(".")[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                imported.add(node.module.split(".")[0])
    imported = {m for m in imported if m.startswith("omni_") or m == "rclpy"} - {pkg}
    assert imported - declared == set(), f"{pkg} imports {sorted(imported - declared)} without declaring them"
    stale = (declared & set(PROJECT_PACKAGES)) - imported
    assert stale == set(), f"{pkg}/package.xml declares {sorted(stale)}, which it does not import"


def test_second_make_install_has_nothing_to_do() -> None:
    """Stamps keyed on content: with nothing changed, `make install` must be a no-op."""
    make = shutil.which("make")
    if make is None:
        pytest.skip("make is not installed")
    result = subprocess.run([make, "-q", "install"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, "make install is out of date (pyproject.toml or omni_msgs/ changed?): run make install"


# --- tools/ament_register.py on a scratch prefix ------------------------------------------


def _scratch_prefix(tmp_path: Path) -> Path:
    prefix = tmp_path / "prefix"
    (prefix / "bin").mkdir(parents=True)
    (prefix / "bin" / "python").symlink_to(sys.executable)
    return prefix


def _pyproject(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "src" / "pyproject.toml"
    path.parent.mkdir(exist_ok=True)
    path.write_text(body)
    return path


def test_register_maps_scripts_to_their_top_level_package_and_skips_others(tmp_path: Path) -> None:
    prefix = _scratch_prefix(tmp_path)
    pyproject = _pyproject(
        tmp_path,
        '[project.scripts]\nplant = "omni_sim.node:main"\nomni = "omni_bringup.cli:main"\n'
        'tool = "numpy.linalg:main"\n',
    )
    log = ament_register.register(prefix, pyproject, pyproject.parent)
    assert (prefix / "lib" / "omni_sim" / "plant").is_file()
    assert (prefix / "lib" / "omni_bringup" / "omni").is_file()
    assert not (prefix / "lib" / "numpy").exists()
    assert any("'tool'" in line and "skipped" in line for line in log)
    for pkg in PROJECT_PACKAGES:
        assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / pkg).is_file()


def test_register_honours_package_override_and_removes_stale_executables(tmp_path: Path) -> None:
    prefix = _scratch_prefix(tmp_path)
    first = _pyproject(tmp_path, '[project.scripts]\nold = "omni_sim.node:main"\nkeep = "omni_sim.node:main"\n')
    ament_register.register(prefix, first, first.parent)
    foreign = prefix / "lib" / "omni_sim" / "hand_written"
    foreign.write_text("#!/bin/sh\n")
    second = _pyproject(
        tmp_path,
        '[project.scripts]\nkeep = "omni_sim.node:main"\nfc = "omni_allocator.fc:main"\n'
        '[tool.omni.ament.executables]\nfc = "omni_mavlink"\n',
    )
    ament_register.register(prefix, second, second.parent)
    assert not (prefix / "lib" / "omni_sim" / "old").exists()
    assert (prefix / "lib" / "omni_sim" / "keep").is_file()
    assert (prefix / "lib" / "omni_mavlink" / "fc").is_file()
    assert not (prefix / "lib" / "omni_allocator" / "fc").exists()
    assert foreign.is_file(), "a file the tool did not write must be left alone"


def test_registered_executable_runs_the_entry_point_and_returns_its_code(tmp_path: Path) -> None:
    pkg = tmp_path / "mods" / "omni_sim"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "node.py").write_text(
        "import sys\nclass App:\n    @staticmethod\n    def run():\n"
        "        print('args', sys.argv[1:])\n        return 3\n"
    )
    prefix = _scratch_prefix(tmp_path)
    pyproject = _pyproject(tmp_path, '[project.scripts]\nplant = "omni_sim.node:App.run"\n')
    ament_register.register(prefix, pyproject, pyproject.parent)
    env = dict(os.environ, PYTHONPATH=str(tmp_path / "mods"))
    result = subprocess.run(
        [str(prefix / "lib" / "omni_sim" / "plant"), "--x", "1"], env=env, capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 3, result.stderr
    assert "args ['--x', '1']" in result.stdout


def test_long_interpreter_path_uses_the_sh_trampoline(tmp_path: Path) -> None:
    long_python = Path("/" + "d" * 200) / "bin" / "python"
    text = ament_register.executable_text(long_python, "plant", "omni_sim.node", "main")
    assert text.startswith("#!/bin/sh\n")
    assert f'exec\' "{long_python}" "$0" "$@"' in text
    compile(text, "plant", "exec")  # the trampoline lines are valid Python too


def test_malformed_entry_point_is_rejected_with_its_text() -> None:
    with pytest.raises(ValueError, match="omni_sim.node"):
        ament_register.parse_entry_point("omni_sim.node")


def test_ament_register_knows_every_project_package() -> None:
    """A package missing from the tool's list would have no marker: `ros2 pkg list` would not show it."""
    assert sorted(ament_register.DEFAULT_PACKAGES) == list(PROJECT_PACKAGES)
