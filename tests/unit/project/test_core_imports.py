"""Every ROS-free core imports in a process where importing rclpy fails."""

import pkgutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
CORE_PACKAGES = ["omni_model", "omni_position_ctrl", "omni_attitude_ctrl", "omni_allocator", "omni_sim", "omni_mocap_bridge",
                 "omni_harness", "omni_campaign"]
# Modules that are ROS nodes by design: thin wrappers, allowed to import rclpy.
NODE_MODULE_NAMES = {"node", "nodes"}


def core_modules() -> list[str]:
    names = []
    for package in CORE_PACKAGES:
        names.append(package)
        for info in pkgutil.iter_modules([str(ROOT / package)]):
            if info.name.split("_")[0] in NODE_MODULE_NAMES or info.name.endswith("_node"):
                continue
            names.append(f"{package}.{info.name}")
    return names


def test_cores_import_without_rclpy():
    modules = core_modules()
    script = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'rclpy' or name.startswith('rclpy.') or name.endswith('_msgs') or '_msgs.' in name:\n"
        "            raise ImportError('blocked: ' + name)\n"
        "sys.meta_path.insert(0, Block())\n"
        "import importlib\n"
        f"for m in {modules!r}:\n"
        "    importlib.import_module(m)\n"
        "print('imported', len(sys.modules))\n"
    )
    result = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert len(modules) >= len(CORE_PACKAGES)
