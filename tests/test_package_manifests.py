"""Every package's package.xml declares what its modules import (issue 10, item 8).

``rosdep install --from-paths src`` installs only what the manifests name, so an import without
a declared rosdep key (or an entry in the manifest's pip-only comment) breaks a full ROS install
while the pip set-up still works.
"""

import ast
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGES = ("inverter_plant", "hinf_controller", "scenario_runner")

#: Import name -> rosdep key, where the two differ.
ROSDEP_KEYS = {
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib",
}

#: Import name -> pip distribution, for the dependencies rosdep has no key for.
PIP_NAMES = {
    "control": "control",
    "slycot": "slycot",
    "clarabel": "clarabel",
    "mcap": "mcap",
    "mcap_ros2": "mcap-ros2-support",
    "dask": "dask",
    "distributed": "distributed",
}


def third_party_imports(package: str) -> set[str]:
    names = set()
    for path in (SRC / package / package).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names.update(alias.name.split(".")[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return {name for name in names if name not in sys.stdlib_module_names and name != package}


def manifest(package: str) -> tuple[set[str], set[str]]:
    """The exec_depend keys and the pip-only names of the manifest's comment."""
    text = (SRC / package / "package.xml").read_text()
    keys = {e.text for e in ET.fromstring(text).iter("exec_depend")}
    comment = re.search(r"<!-- pip-only \(no rosdep key\): ([^;]*);", text)
    pip_only = {name.strip() for name in comment.group(1).split(",")} if comment else set()
    return keys, pip_only


@pytest.mark.parametrize("package", PACKAGES)
def test_every_import_is_declared(package):
    keys, pip_only = manifest(package)
    missing = []
    for name in sorted(third_party_imports(package)):
        if name in PIP_NAMES:
            if PIP_NAMES[name] not in pip_only:
                missing.append(f"{name} (pip-only: name {PIP_NAMES[name]} in the comment)")
        elif ROSDEP_KEYS.get(name, name) not in keys:
            missing.append(f"{name} (exec_depend {ROSDEP_KEYS.get(name, name)})")
    assert not missing, f"{package}/package.xml does not declare: {', '.join(missing)}"


@pytest.mark.parametrize("package", PACKAGES)
def test_pip_only_dependencies_are_pinned(package):
    requirements = (SRC.parent / "requirements.txt").read_text()
    _, pip_only = manifest(package)
    for name in pip_only:
        assert re.search(rf"^{re.escape(name)}==", requirements, re.M), name
