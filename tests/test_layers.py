"""Import layers: `jaxgrasp` is the base, `train` and `planner` sit on it side by side.

The imports of every module are read with `ast` (top-level and inside functions, relative ones
resolved, and the strings given to `importlib.import_module` / `__import__`), so a lazy or
by-string import counts as much as a top-level one.
"""

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("jaxgrasp", "train", "planner")
#: layer -> the layers it may import (besides itself). `planner.bench` (the benchmark harness,
#: sweeps and tuning) sits on the planning library `planner`, which never imports it back.
ALLOWED = {"jaxgrasp": set(), "train": {"jaxgrasp"}, "planner": {"jaxgrasp"},
           "planner.bench": {"jaxgrasp", "planner"}}


def layer_of(module: str) -> str:
    """The layer a module belongs to: `planner.bench...` or its top-level package."""
    if module.split(".")[:2] == ["planner", "bench"]:
        return "planner.bench"
    return module.split(".")[0]


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(source: str, module: str, is_package: bool) -> set[str]:
    """Absolute names of the project modules that `source` (module `module`) imports."""
    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = module.split(".")
                anchor = anchor if is_package else anchor[:-1]
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            found.add(base)
            found |= {f"{base}.{a.name}" for a in node.names}
        elif (isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)
              and getattr(node.func, "attr", getattr(node.func, "id", None))
              in ("import_module", "__import__")):
            found.add(node.args[0].value)
    return {m for m in found if m.split(".")[0] in PACKAGES}


def import_graph(root: Path) -> dict[str, set[str]]:
    """module -> the project modules (existing ones; `from pkg import name` counts as pkg) it
    imports."""
    files = {module_name(p, root): p for pkg in PACKAGES for p in (root / pkg).rglob("*.py")}
    graph = {}
    for mod, path in files.items():
        deps = imported_modules(path.read_text(), mod, path.name == "__init__.py")
        graph[mod] = {d for d in deps if d in files and d != mod}
    return graph


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    out = []
    for mod, deps in graph.items():
        layer = layer_of(mod)
        out += [f"{mod} imports {d}" for d in sorted(deps)
                if layer_of(d) not in ALLOWED[layer] | {layer}]
    return out


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Import cycles among modules (package __init__ re-exports left out: importing a package's
    submodule always runs its __init__, which is no cycle of the code)."""
    nodes = {m for m in graph if m not in PACKAGES and not _is_package(m, graph)}
    edges = {m: {d for d in graph[m] if d in nodes} for m in nodes}
    found, state = [], {}

    def visit(m, path):
        state[m] = "open"
        for d in sorted(edges[m]):
            if state.get(d) == "open":
                found.append(path[path.index(d):] + [d])
            elif d not in state:
                visit(d, path + [d])
        state[m] = "done"

    for m in sorted(nodes):
        if m not in state:
            visit(m, [m])
    return found


def _is_package(mod: str, graph) -> bool:
    return any(other.startswith(mod + ".") for other in graph)


def test_project_layers_hold():
    graph = import_graph(ROOT)
    assert {"jaxgrasp.models.loading", "train.loop", "planner.bench.demo"} <= set(graph)
    assert upward_imports(graph) == []
    assert cycles(graph) == []


_TRAIN_MODULES = """
import sys
def train_modules():
    return sorted(m for m in sys.modules if m == "train" or m.startswith("train."))
import jaxgrasp.models, planner.bench.demo, planner.bench.grasp_command
print(train_modules())
import train.checkpoint
print(train_modules())
"""


def test_inference_needs_no_train_code():
    """What the imports do when they run (an entry point, a plugin or a by-name import that `ast`
    cannot follow would show here): loading a model, the demo and `jaxgrasp grasp` imports no
    `train` module; importing one shows in the same probe."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT),
                                                        os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, "-c", _TRAIN_MODULES], capture_output=True, text=True,
                          cwd=ROOT, env=env, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    inference, control = done.stdout.splitlines()
    assert inference == "[]"
    assert "'train.checkpoint'" in control


@pytest.fixture
def fake_project(tmp_path):
    def make(files: dict[str, str]) -> Path:
        for pkg in PACKAGES:
            (tmp_path / pkg).mkdir()
            (tmp_path / pkg / "__init__.py").write_text("")
        for name, text in files.items():
            (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
            (tmp_path / name).write_text(text)
        return tmp_path
    return make


@pytest.mark.parametrize("source", [
    "import train.loop\n",
    "from train import loop\n",
    "def f():\n    from planner import demo\n",
    "import importlib\nM = importlib.import_module('train.loop')\n",
    "M = __import__('planner.demo')\n",
])
def test_an_upward_import_is_caught(fake_project, source):
    root = fake_project({"jaxgrasp/base.py": source, "train/loop.py": "", "planner/demo.py": ""})
    assert upward_imports(import_graph(root)) != []


def test_a_side_import_between_train_and_planner_is_caught(fake_project):
    root = fake_project({"planner/demo.py": "from train.checkpoint import load_model\n",
                         "train/checkpoint.py": ""})
    assert upward_imports(import_graph(root)) == ["planner.demo imports train.checkpoint"]


def test_the_planning_library_never_imports_its_harness(fake_project):
    root = fake_project({
        "planner/bench/__init__.py": "", "planner/bench/build.py": "import planner.pipeline\n",
        "planner/pipeline.py": "def f():\n    import planner.bench.build\n",
    })
    assert upward_imports(import_graph(root)) == ["planner.pipeline imports planner.bench.build"]



def test_a_cycle_is_caught_also_through_a_relative_and_a_lazy_import(fake_project):
    root = fake_project({
        "train/loop.py": "from .checkpoint import save\n",
        "train/checkpoint.py": "def load():\n    from train.loop import build\n",
    })
    assert cycles(import_graph(root)) == [["train.checkpoint", "train.loop", "train.checkpoint"]]
