"""The GPU check script runs on the CPU at tiny size, importing neither TorchRL, TensorDict nor MuJoCo.

The GPU machines it is meant for have torch and transformers only: every process of the
run (including the DDP workers it spawns) gets an import hook that refuses those packages.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[1]
BLOCKER = """
import importlib.abc, sys
class _Refuse(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split(".")[0] in ("tensordict", "torchrl", "mujoco", "metaworld", "gymnasium", "robosuite", "ray"):
            raise ImportError("not on the GPU machine: " + name)
sys.meta_path.insert(0, _Refuse())
"""


def test_gpu_check_runs_on_cpu_without_the_simulation_stack(tmp_path):
    (tmp_path / "sitecustomize.py").write_text(BLOCKER)
    out = tmp_path / "gpu_check.json"
    env = os.environ | {"PYTHONPATH": f"{tmp_path}{os.pathsep}{ROOT}", "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable,
        str(ROOT / "benchmarks" / "gpu_check.py"),
        "--config",
        "tiny",
        "--ddp-config",
        "tiny",
        "--repeats",
        "3",
        "--ddp-steps",
        "2",
        "--ddp-batch",
        "4",
        "--data-workers",
        "1",
        "--threads",
        "1",
        "--out",
        str(out),
    ]
    result = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    check = subprocess.run([sys.executable, "-c", "import tensordict"], env=env, capture_output=True, text=True)
    assert check.returncode != 0 and "not on the GPU machine" in check.stderr  # the hook was active
    report = json.loads(out.read_text())
    q = report["query_checks"]
    assert report["device_type"] == "cpu" and "CPU" in report["device"]
    assert q["config"] == "tiny" and q["parameters"] > 0 and q["query"]["median_ms"] > 0
    assert q["head_recomputed_kv"]["median_ms"] > 0 and q["jcac_head"]["p90_ms"] >= q["jcac_head"]["median_ms"]
    assert report["ddp"]["processes"] == 2 and report["ddp"]["backend"] == "gloo" and report["ddp"]["first_loss"] > 0
    assert report["ddp"]["data_workers"] == 1
    for line in ("query, tiny", "K/V recomputed", "JCAC head", "DDP training, tiny, 2 x gloo"):
        assert line in result.stdout
