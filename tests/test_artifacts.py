"""The artifact resolver: artifact:NAME found on one documented search path, from any directory."""

import pytest

from fabrivla_rl.artifacts import REFERENCE_POLICY, resolve, search_path
from fabrivla_rl.errors import DataError


def test_names_resolve_in_search_order_and_plain_paths_stay_paths(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # not the checkout: the lookup does not depend on the working directory
    assert (resolve(REFERENCE_POLICY) / "config.json").is_file()
    assert (
        resolve("artifact:libero_policy/checkpoint").parent.parent.name == "artifacts"
    )  # the checkout's artifacts folder
    own = tmp_path / "mine" / "reference_policy_v3" / "checkpoint"
    own.mkdir(parents=True)
    monkeypatch.setenv("FABRIVLA_ARTIFACTS", str(tmp_path / "mine"))
    assert search_path()[0] == tmp_path / "mine" and resolve(REFERENCE_POLICY) == own  # the user's copy first
    assert str(resolve("runs/x")) == "runs/x"


@pytest.mark.parametrize("name", ["artifact:nope/checkpoint", "artifact:../etc", "artifact:"])
def test_a_missing_or_malformed_name_is_one_line(name):
    with pytest.raises(DataError) as err:
        resolve(name)
    assert "\n" not in str(err.value) and ("not found" in str(err.value) or "relative path" in str(err.value))


def test_the_demo_defaults_to_the_bundled_reference_policy_and_refuses_a_missing_one_in_one_line(tmp_path, capsys):
    from fabrivla_rl.cli import main
    from fabrivla_rl.studies.demo.plan import DemoRequest

    assert DemoRequest().policy == REFERENCE_POLICY  # resolvable: the request checks it exists
    for policy, message in [("artifact:nope/checkpoint", "artifact 'nope/checkpoint' not found"), ("nope", "--policy")]:
        assert main(["demo", "--out", str(tmp_path / "d"), "--policy", policy, "--no-progress"]) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "d").exists()
