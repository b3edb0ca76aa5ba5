"""Layering: importing the package, the suite registry, analysis and studies loads no suite simulator."""

import json
import subprocess
import sys

SIMULATORS = ("metaworld", "robosuite", "libero", "mani_skill", "sapien")

PROBE = """
import importlib, json, pkgutil, sys
import fabrivla_rl, fabrivla_rl.envs, fabrivla_rl.analysis, fabrivla_rl.studies
loaded = {}
def top(): return sorted({m.split('.')[0] for m in sys.modules})
for package in (fabrivla_rl.analysis, fabrivla_rl.studies):
    for info in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
        importlib.import_module(info.name)
        loaded[info.name] = top()
loaded["fabrivla_rl.envs"] = top()
print(json.dumps(loaded))
"""

ANALYSIS_ONLY = """
import importlib, json, pkgutil, sys
import fabrivla_rl.analysis
names = [i.name for i in pkgutil.walk_packages(fabrivla_rl.analysis.__path__, "fabrivla_rl.analysis.")]
for name in names:
    importlib.import_module(name)
print(json.dumps({"modules": names, "loaded": sorted({m.split('.')[0] for m in sys.modules})}))
"""


def _fresh(code: str) -> dict:
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(result.stdout.strip().splitlines()[-1])


def test_no_suite_simulator_is_loaded_by_the_package_envs_analysis_or_studies():
    loaded = _fresh(PROBE)
    assert "fabrivla_rl.studies.stress.report" in loaded and "fabrivla_rl.analysis.success" in loaded
    for module, tops in loaded.items():
        assert not set(SIMULATORS) & set(tops), f"{module} loaded {set(SIMULATORS) & set(tops)}"


def test_analysis_loads_neither_torchrl_nor_any_env():
    probe = _fresh(ANALYSIS_ONLY)
    assert len(probe["modules"]) >= 2
    assert "torchrl" not in probe["loaded"] and "mujoco" not in probe["loaded"]
    assert not set(SIMULATORS) & set(probe["loaded"])


def test_the_registry_names_a_suite_without_importing_its_simulator():
    tops = _fresh(
        "import json, sys; from fabrivla_rl.envs import get_suite; s = [get_suite(n) for n in "
        "('mt50', 'libero-safety', 'd1t', 'maniskill')]; "
        "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))"
    )
    assert not {"metaworld", "robosuite", "libero", "mujoco", "torchrl", "mani_skill", "sapien", "gymnasium"} & set(
        tops
    )
