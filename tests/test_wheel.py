"""The library outside the checkout: a non-editable wheel in a fresh venv finds its bundled artifacts."""

import json
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def fresh_venv(tmp_path_factory):
    """A venv with the wheel installed (not editable) and this venv's dependencies visible to it."""
    tmp = tmp_path_factory.mktemp("wheel")
    build = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp), str(ROOT)]
    subprocess.run(build, check=True, capture_output=True)
    (wheel,) = tmp.glob("fabrivla_rl-*.whl")
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    site = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    # a plain path line: the dependencies, but not this checkout's editable-install hook
    Path(site, "deps.pth").write_text(sysconfig.get_path("purelib") + "\n")
    subprocess.run(
        [str(python), "-m", "pip", "install", "--no-deps", "-q", str(wheel)], check=True, capture_output=True
    )
    outside = tmp / "elsewhere"
    outside.mkdir()
    return venv, outside


def _run(venv, cwd, *args):
    return subprocess.run(
        [str(a) for a in args], cwd=cwd, capture_output=True, text=True, env={"PATH": "/usr/bin:/bin"}
    )


@pytest.mark.slow
def test_the_installed_wheel_runs_and_loads_the_reference_policy_through_the_resolver(fresh_venv):
    venv, outside = fresh_venv
    assert _run(venv, outside, venv / "bin" / "fabrivla-rl", "demo", "--help").returncode == 0
    code = (
        "import json, fabrivla_rl; from fabrivla_rl.artifacts import REFERENCE_POLICY;"
        "from fabrivla_rl.policies.loading import load_collection_policy;"
        "p = load_collection_policy(REFERENCE_POLICY);"
        "print(json.dumps([fabrivla_rl.__file__, p.fingerprint, p.suite]))"
    )
    done = _run(venv, outside, venv / "bin" / "python", "-c", code)
    assert done.returncode == 0, done.stderr[-2000:]
    where, fingerprint, suite = json.loads(done.stdout.strip().splitlines()[-1])
    assert Path(where).is_relative_to(venv) and suite == "mt50"  # the wheel's copy, not the checkout
    from fabrivla_rl.artifacts import REFERENCE_POLICY, resolve
    from fabrivla_rl.policies.fabrivla import checkpoint_fingerprint

    assert fingerprint.split(":n_exec")[0] == checkpoint_fingerprint(resolve(REFERENCE_POLICY), 5).split(":n_exec")[0]


@pytest.mark.slow
def test_a_missing_artifact_is_one_line_naming_it(fresh_venv):
    venv, outside = fresh_venv
    done = _run(
        venv, outside, venv / "bin" / "fabrivla-rl", "collect", "--policy", "artifact:nope/checkpoint", "--out", "x"
    )
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert "artifact 'nope/checkpoint' not found" in done.stderr and "FABRIVLA_ARTIFACTS" in done.stderr
