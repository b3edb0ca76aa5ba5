"""The package's layering, read from a static import graph that includes function-level imports.

A layer imports only the layers below it (``[tool.importlinter]`` in pyproject.toml), no module is
part of an import loop, and the light packages load no simulator when imported.
"""

import shutil
import subprocess
import sys
from pathlib import Path

import grimp
import networkx as nx
import pytest

ROOT = Path(__file__).resolve().parents[1]
SIMULATORS = ("mujoco", "metaworld", "robosuite", "libero", "mani_skill", "sapien")
LIGHT = (
    "fabrivla_rl",
    "fabrivla_rl.data",
    "fabrivla_rl.analysis",
    "fabrivla_rl.envs",
    "fabrivla_rl.collectors",
    "fabrivla_rl.collectors.config",
    "fabrivla_rl.policies",
    "fabrivla_rl.policies.jcac",
    "fabrivla_rl.pipelines",
    "fabrivla_rl.studies",
    "fabrivla_rl.studies.declared",
    "fabrivla_rl.studies.stress",
    "fabrivla_rl.studies.stress.plan",
    "fabrivla_rl.studies.closed_loop.plan",
    "fabrivla_rl.studies.d1t.plan",
    "fabrivla_rl.studies.demo.plan",
    "fabrivla_rl.cli",
)


def import_loops(graph) -> list[set[str]]:
    """The groups of modules that import each other, directly or through others (more than one module)."""
    edges = nx.DiGraph((m, d) for m in graph.modules for d in graph.find_modules_directly_imported_by(m))
    return [c for c in nx.strongly_connected_components(edges) if len(c) > 1]


def test_no_module_is_part_of_an_import_loop():
    loops = import_loops(grimp.build_graph("fabrivla_rl"))
    assert not loops, f"import loops: {[sorted(c) for c in loops]}"


def test_the_loop_finder_finds_a_function_level_loop(tmp_path, monkeypatch):
    package = tmp_path / "looped"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "a.py").write_text("from looped import b\n")
    (package / "b.py").write_text("def late():\n    from looped import a\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert import_loops(grimp.build_graph("looped")) == [{"looped.a", "looped.b"}]


def test_a_layer_imports_only_the_layers_below_it():
    lint = shutil.which("lint-imports", path=str(Path(sys.executable).parent)) or shutil.which("lint-imports")
    assert lint, "import-linter is part of the test extra (pip install -e '.[test]')"
    done = subprocess.run([lint, "--no-cache"], cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-1000:]


@pytest.mark.parametrize("module", LIGHT)
def test_light_packages_load_no_simulator(module):
    code = f"import sys, {module}; print(sorted(m for m in {SIMULATORS!r} if m in sys.modules))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]", f"importing {module} loads {done.stdout.strip()}"
