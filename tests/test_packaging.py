"""Packaging: the base install serves `jaxgrasp.ops` / `.models` without the heavy extras, and every
third-party import of the project is declared in pyproject.toml."""

import ast
import json
import os
import re
import subprocess
import sys
import tomllib
from importlib.metadata import packages_distributions

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HEAVY = ("trimesh", "sklearn", "matplotlib", "orbax", "scipy", "networkx", "embreex", "rtree",
         "tqdm")
# Makes any import of a package of HEAVY fail, as on a base install (`pip install jaxgrasp`).
BLOCKER = f"""
import importlib.abc, sys
class Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {HEAVY!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}} (blocked)")
sys.meta_path.insert(0, Blocker())
"""


def _python(code: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    return subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True,
                          env=env, cwd=ROOT, timeout=300)


def test_base_modules_import_no_heavy_packages():
    out = _python(
        "import json, sys\n"
        "import jaxgrasp.ops, jaxgrasp.models, jaxgrasp.modules, jaxgrasp.graph, jaxgrasp.gripper\n"
        "import jaxgrasp.geometry, jaxgrasp.data, jaxgrasp.data.taskgrasp, jaxgrasp.cli\n"
        f"print(json.dumps(sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r}))))")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.splitlines()[-1]) == []


@pytest.fixture(scope="module")
def base_install(tmp_path_factory) -> subprocess.CompletedProcess:
    """One run on an emulated base install (BLOCKER): an op, `--help`, then `make-dataset`."""
    out = tmp_path_factory.mktemp("base_install") / "x"
    return _python(BLOCKER + (
        "import numpy as np\n"
        "from jaxgrasp import ops, cli\n"
        "print(ops.farthest_point_sampling(np.eye(3, dtype=np.float32), 2).tolist())\n"
        "try:\n"
        "    cli.main(['--help'])\n"
        "except SystemExit as e:\n"
        "    print('help exit', e.code)\n"
        f"print('make-dataset exit', cli.main(['make-dataset', '--out', {str(out)!r}]))\n"))


def test_base_install_runs_ops_and_help(base_install):
    assert base_install.returncode == 0, base_install.stderr
    lines = base_install.stdout.splitlines()
    assert lines[0] == "[0, 1]" and "help exit 0" in lines
    assert "make-dataset" in "\n".join(lines[1:lines.index("help exit 0")])  # in the help text


def test_world_command_on_a_base_install_names_the_extra(base_install):
    assert "make-dataset exit 1" in base_install.stdout.splitlines()
    assert ("make-dataset needs the world extra, pip install 'jaxgrasp[world]'"
            in base_install.stderr)


def _requirement_names(reqs):
    names = set()
    for req in reqs:
        name = re.match(r"[A-Za-z0-9_.-]+", req).group(0).lower().replace("_", "-")
        if name != "jaxgrasp":
            names.add(name)
    return names


def _third_party_imports(package: str) -> set:
    found = set()
    for dirpath, _, files in os.walk(os.path.join(ROOT, package)):
        for name in files:
            if name.endswith(".py"):
                with open(os.path.join(dirpath, name)) as f:
                    tree = ast.parse(f.read())
                for node in ast.walk(tree):
                    if isinstance(node, ast.Import):
                        found |= {a.name.split(".")[0] for a in node.names}
                    elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                        found.add(node.module.split(".")[0])
    return found - set(sys.stdlib_module_names) - {"jaxgrasp", "train", "planner", "__future__"}


def test_every_import_is_declared_in_the_right_extra():
    with open(os.path.join(ROOT, "pyproject.toml"), "rb") as f:
        project = tomllib.load(f)["project"]
    extras = project["optional-dependencies"]
    base = _requirement_names(project["dependencies"])
    assert not base & {"trimesh", "scikit-learn", "matplotlib", "orbax-checkpoint", "embreex"}
    world = base | _requirement_names(extras["world"])
    layers = {"train": world | _requirement_names(extras["train"]),
              # `jaxgrasp tune` (planner/bench/tune.py) imports optuna only when it runs: its own
              # extra. `--ray` (planner/bench/cluster.py) imports ray only when it runs: the
              # cluster extra.
              "planner": world | _requirement_names(extras["plan"])
              | _requirement_names(extras["tune"]) | _requirement_names(extras["cluster"])}
    dists = packages_distributions()
    # `jaxgrasp.sim` (MuJoCo, CoACD) is its own extra, beside the layers.
    sim = world | _requirement_names(extras["sim"])
    for package, declared in (("jaxgrasp", world | layers["train"] | layers["planner"] | sim),
                              *layers.items()):
        for module in _third_party_imports(package):
            names = {d.lower().replace("_", "-") for d in dists.get(module, [module])}
            assert names & declared, f"{package} imports {module} ({names}), not in its extras"
    assert set(extras["all"]) == {"jaxgrasp[world,train,plan,tune,sim,cluster]"}
    assert "jaxgrasp[all]" in extras["test"]
