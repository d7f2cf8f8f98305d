"""package.xml against the code: every module the package imports has its rosdep key, every key
is used, and the pip-only libraries are in setup.py's extras."""
import ast
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
RUN_CODE = ('aghf_planner', 'msg_adapters', 'launch')  # what the package installs and runs
TEST_CODE = ('test',)
# This repo's own modules: its packages, and the test and bench modules one another imports.
LOCAL = ({'aghf_planner', 'msg_adapters'} | {p.stem for p in (ROOT / 'test').glob('*.py')}
         | {p.stem for p in (ROOT / 'bench').glob('*.py')})
# aghf_interfaces is built by this package itself (CMakeLists.txt): no key, no dependency.
BUILT_HERE = {'aghf_interfaces'}

# Imported module -> rosdep key, for the modules that are not ROS packages of their own name.
# Checked against rosdistro's rosdep/python.yaml (the -pip keys install from PyPI).
ROSDEP_KEYS = {
    'numpy': 'python3-numpy',
    'scipy': 'python3-scipy',
    'sympy': 'python3-sympy',
    'yaml': 'python3-yaml',
    'matplotlib': 'python3-matplotlib',
    'pytest': 'python3-pytest',
    'hypothesis': 'python3-hypothesis',
    'rosbags': 'python3-rosbags-pip',
    # mcap has no key of its own: the mcap-ros2-support key installs it with mcap_ros2.
    'mcap': 'mcap-ros2-support',
    'mcap_ros2': 'mcap-ros2-support',
}
# Keys that no Python import names, and why they are needed.
NOT_IMPORTED = {
    'ament_cmake': 'the build type',
    'ament_cmake_python': 'installs the Python packages (CMakeLists.txt)',
    'rosidl_default_generators': 'generates aghf_interfaces',
    'rosidl_default_runtime': "aghf_interfaces' generated code at run time",
    'action_msgs': "the action's goal status (rclpy.action), imported by the tests",
}
# Python libraries installed from PyPI where no rosdep key fits the import name: each in a
# setup.py extra (dask's distributed runs `aghf-plan --batch --dask`, the dask extra).
PIP_ONLY = {'mcap': 'mcap', 'distributed': 'dask[distributed]'}


def _dependencies() -> dict[str, set[str]]:
    """package.xml's keys by kind: build (buildtool/build/depend), run (exec/depend), test."""
    root = ET.parse(ROOT / 'package.xml').getroot()
    kinds = {'build': set(), 'run': set(), 'test': set()}
    for element in root:
        key = (element.text or '').strip()
        if element.tag in ('buildtool_depend', 'build_depend', 'depend'):
            kinds['build'].add(key)
        if element.tag in ('exec_depend', 'depend'):
            kinds['run'].add(key)
        if element.tag == 'test_depend':
            kinds['test'].add(key)
    return kinds


def _imports(folders: tuple[str, ...]) -> dict[str, set[str]]:
    """Top-level third-party modules imported by the Python files in ``folders``, by file."""
    found: dict[str, set[str]] = {}
    for folder in folders:
        for path in sorted((ROOT / folder).rglob('*.py')):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Import):
                    names = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    top = name.split('.')[0]
                    if top not in sys.stdlib_module_names and top not in LOCAL:
                        found.setdefault(top, set()).add(str(path.relative_to(ROOT)))
    return found


def _key(module: str) -> str:
    return ROSDEP_KEYS.get(module, module)


def test_every_module_the_package_runs_has_a_run_dependency():
    run = _dependencies()['run']
    missing = {m: sorted(files) for m, files in _imports(RUN_CODE).items()
               if m not in BUILT_HERE and _key(m) not in run and m not in PIP_ONLY}
    assert missing == {}, f'imported but not an exec_depend/depend: {missing}'


def test_every_module_the_tests_import_has_a_run_or_test_dependency():
    deps = _dependencies()
    declared = deps['run'] | deps['test']
    missing = {m: sorted(files) for m, files in _imports(TEST_CODE).items()
               if m not in BUILT_HERE and _key(m) not in declared}
    assert missing == {}, f'imported by the tests but not declared: {missing}'


def test_every_declared_dependency_is_used():
    deps = _dependencies()
    used = {_key(m) for m in _imports(RUN_CODE + TEST_CODE)} | set(NOT_IMPORTED)
    unused = (deps['build'] | deps['run'] | deps['test']) - used
    # The interface packages aghf_interfaces' messages refer to (its package.xml has the same).
    interface_deps = set(_interface_dependencies())
    assert unused - interface_deps == set(), f'declared but never used: {sorted(unused)}'


def _interface_dependencies() -> list[str]:
    root = ET.parse(ROOT / 'aghf_interfaces' / 'package.xml').getroot()
    return [(e.text or '').strip() for e in root if e.tag.endswith('depend')]


def test_the_interface_packages_dependencies_are_the_root_packages_too():
    # colcon and rosdep read only the root package.xml (they never look inside a package).
    deps = _dependencies()
    declared = deps['build'] | deps['run']
    assert set(_interface_dependencies()) - {'ament_cmake'} <= declared
    assert 'aghf_interfaces' not in declared | deps['test']


@pytest.mark.parametrize('module, package', sorted(PIP_ONLY.items()))
def test_a_library_without_its_own_key_is_in_the_setup_py_extras(module, package):
    assert module in _imports(RUN_CODE)
    setup_py = (ROOT / 'setup.py').read_text()
    extras = setup_py[setup_py.index('extras_require'):]
    assert f"'{package}'" in extras[: extras.index('}')]


def test_the_readme_rosdep_line_ignores_the_workspace_sources():
    lines = [line for path in (ROOT / 'README.md', ROOT / 'docs' / 'node.md')
             for line in path.read_text().splitlines() if 'rosdep install' in line]
    assert lines and all('--ignore-src' in line for line in lines), lines
