"""Every package.xml declares what its code imports (so ``rosdep install --from-paths src``
on a ROS install leaves no node that fails at import).

Third-party modules map to their rosdep keys; a module with no rosdep key must be named in
the README's ROS-install section as what pip has to add. ROS packages (rclpy, the message
packages) are declared under their own names; the suite's packages depend on each other as
they import each other.
"""
import ast
from pathlib import Path
import re
import sys
import xml.etree.ElementTree as ET

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ('piezo_msgs_py', 'piezo_stage_sim', 'piezo_controllers', 'piezo_lab', 'piezo_gcs')
ROSDEP_KEYS = {'numpy': 'python3-numpy', 'scipy': 'python3-scipy',
               'matplotlib': 'python3-matplotlib', 'yaml': 'python3-yaml',
               'numba': 'python3-numba', 'rosbags': 'python3-rosbags-pip'}
"""Module -> rosdep key (rosdistro rosdep/python.yaml)."""
PIP_ONLY = {'mcap': 'mcap', 'dask': 'dask', 'distributed': 'distributed',
            'foxglove': 'foxglove-sdk', 'websockets': 'websockets'}
"""Module -> PyPI name, for modules rosdep has no key for (the README says to pip them)."""
ROS = {'rclpy', 'rcl_interfaces', 'builtin_interfaces', 'std_msgs', 'sensor_msgs',
       'trajectory_msgs', 'diagnostic_msgs', 'rosgraph_msgs', 'launch', 'launch_ros'}


def _imports(package: str) -> set[str]:
    """Top-level modules imported anywhere in the package's sources and launch files."""
    files = list((ROOT / 'src' / package / package).rglob('*.py'))
    files += list((ROOT / 'src' / package).glob('launch/*.py'))
    found = set()
    for path in files:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                found.update(a.name.split('.')[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                found.add(node.module.split('.')[0])
    return found - set(sys.stdlib_module_names) - {'__future__', package}


def _declared(package: str) -> set[str]:
    root = ET.parse(ROOT / 'src' / package / 'package.xml').getroot()
    return {e.text.strip() for tag in ('depend', 'exec_depend') for e in root.iter(tag)}


@pytest.mark.parametrize('package', PACKAGES)
def test_package_xml_declares_every_runtime_import(package):
    declared = _declared(package)
    docs = '\n'.join(p.read_text() for p in [ROOT / 'README.md', *ROOT.glob('docs/*.md')])
    missing = []
    for module in sorted(_imports(package)):
        if module in PIP_ONLY:
            if not re.search(rf'pip install[^\n`]*\b{re.escape(PIP_ONLY[module])}\b', docs):
                missing.append(f'{module} (no rosdep key: the README must say '
                               f'`pip install {PIP_ONLY[module]}`)')
            continue
        key = ROSDEP_KEYS.get(module, module if (module in ROS or module in PACKAGES)
                              else None)
        if key is None:
            missing.append(f'{module} (unknown: add it to ROSDEP_KEYS or PIP_ONLY)')
        elif key not in declared:
            missing.append(f'{module} -> <exec_depend>{key}</exec_depend>')
    assert not missing, f'{package}/package.xml lacks: ' + ', '.join(missing)
