"""CLI options generated from the request dataclasses: one declaration per option, errors by setting."""

import argparse
import json
from dataclasses import MISSING, dataclass, field, fields

import pytest

from fabrivla_rl.cli import DEMO_OPTIONS_BY_HAND, build_parser, main
from fabrivla_rl.collectors.demo_config import DemoConfig
from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.options import add_options, flag_message, request_from, setting
from fabrivla_rl.pipelines.dagger import DaggerRequest
from fabrivla_rl.pipelines.train_command import TrainCommand
from fabrivla_rl.studies.demo.plan import DemoRequest


@dataclass
class Request:
    out: str = field(metadata=setting("where"))
    steps: int = field(default=5, metadata=setting("how many"))
    lr: float = 1e-3
    fast: bool = False
    shuffle: bool = True
    tasks: tuple[str, ...] | None = None
    limit: int | None = field(default=None, metadata=setting("horizon", flag="--max-steps"))


def test_types_defaults_required_and_renamed_flags_come_from_the_dataclass():
    parser = argparse.ArgumentParser()
    add_options(parser, Request)
    args = parser.parse_args(["--out", "o", "--fast", "--no-shuffle", "--tasks", "a,b", "--max-steps", "7"])
    assert request_from(Request, args) == Request("o", 5, 1e-3, True, False, ("a", "b"), 7)
    assert request_from(Request, parser.parse_args(["--out", "o"])) == Request("o")
    with pytest.raises(SystemExit):
        parser.parse_args([])  # out has no default: a required option
    assert "how many (default 5)" in parser.format_help()


@pytest.mark.parametrize(
    "command,cls",
    [("demo", DemoRequest), ("dagger", DaggerRequest), ("train", TrainCommand), ("collect-demos", DemoConfig)],
)
def test_the_cli_defaults_are_the_requests(command, cls):
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)).choices[command]
    defaults = {a.dest: a.default for a in sub._actions}
    for f in fields(cls):
        if f.default is not MISSING and f.name in defaults:
            assert defaults[f.name] == f.default, f.name
    by_hand = DEMO_OPTIONS_BY_HAND if cls is DemoConfig else ()
    assert {f.name for f in fields(cls) if f.name not in by_hand} <= set(defaults)  # every setting is an option


def test_train_settings_become_the_structured_request_with_the_recipe_for_the_rest():
    args = build_parser().parse_args(
        ["train", "--data", "d", "--out", "o", "--config", "tiny", "--steps", "7", "--no-augment", "--labels", "a,b"]
    )
    request = request_from(TrainCommand, args).request()
    assert (request.train.steps, request.train.augment, request.labels) == (7, False, ("a", "b"))
    assert request.train.batch_size == 32 and request.launch.accumulate == 1  # the tiny recipe's, the default


def test_a_train_or_collect_demos_error_names_the_flag(capsys):
    assert main(["train", "--data", "d", "--out", "o", "--accumulate", "0"]) == 2
    assert "--accumulate must be >= 1 and --data-workers >= 0" in capsys.readouterr().err
    assert main(["collect-demos", "--tasks", "reach-v3", "--out", "o", "--image-stride", "0"]) == 2
    assert "--image-stride must be >= 1" in capsys.readouterr().err


def test_library_errors_name_the_setting_and_the_cli_writes_the_flag(capsys):
    with pytest.raises(ConfigurationError) as err:
        DemoRequest(dev=3)
    assert "dev and calibration need" in str(err.value) and "--" not in str(err.value)
    assert flag_message(str(err.value), err.value.settings, DemoRequest).startswith("--dev and --calibration need")
    assert main(["dagger", "--policy", "docs", "--data", "x", "--out", "y", "--max-steps", "5", "--rounds", "0"]) == 2
    assert "--rounds, --episodes and --steps must be >= 1" in capsys.readouterr().err
    assert (
        flag_message("limit must be > 0, and limit too", ("limit",), Request)
        == "--max-steps must be > 0, and limit too"
    )


@pytest.mark.parametrize("command", ["collect", "eval"])
def test_the_collection_options_are_collect_config_fields_with_the_commands_own_worker_default(command):
    from fabrivla_rl.cli import _collection_config
    from fabrivla_rl.collectors.config import CollectConfig

    args = build_parser().parse_args([command, "--out", "o"])
    config = _collection_config(args)
    assert CollectConfig().workers == 1 and config.workers == 2  # declared once, with the command's default
    assert config == CollectConfig(workers=2)  # every other option at the library's default
    args = build_parser().parse_args([command, "--out", "o", "--max-steps", "9", "--references", "0.5", "--serial"])
    config = _collection_config(args)
    assert (config.max_episode_steps, config.reference_fraction, config.concurrent) == (9, 0.5, False)
    assert config.policy == CollectConfig().policy  # --policy is the policy, not the run's label


@pytest.mark.parametrize(
    "command, flags",
    [
        ("train", ["--data", "d", "--out", "o", "--steps", "7", "--no-augment"]),
        ("collect", ["--out", "o", "--episodes", "3", "--workers", "1", "--conditions", "brightness@0.6"]),
        ("eval", ["--out", "o", "--tasks", "mt10", "--max-steps", "50"]),
        ("demo", ["--out", "o", "--episodes", "4", "--tasks", "reach-v3"]),
    ],
)
def test_print_config_writes_a_file_that_config_file_reads_back_and_flags_win(command, flags, tmp_path, capsys):
    assert main([command, *flags, "--print-config"]) == 0
    printed = json.loads(capsys.readouterr().out)
    path = tmp_path / "settings.json"
    path.write_text(json.dumps(printed))
    assert main([command, "--config-file", str(path), "--print-config"]) == 0  # required options from the file
    assert json.loads(capsys.readouterr().out) == printed
    assert main([command, "--config-file", str(path), "--out", "elsewhere", "--print-config"]) == 0
    assert json.loads(capsys.readouterr().out) == {**printed, "out": "elsewhere"}  # the flag wins
    yaml_path = tmp_path / "settings.yaml"
    yaml_path.write_text("out: from-yaml\n")
    assert main([command, *flags, "--config-file", str(yaml_path), "--print-config"]) == 0
    assert json.loads(capsys.readouterr().out)["out"] == "o"


def test_a_config_file_with_an_unknown_setting_is_one_line(tmp_path, capsys):
    path = tmp_path / "settings.json"
    path.write_text(json.dumps({"out": "o", "episods": 3}))
    assert main(["collect", "--config-file", str(path)]) == 2
    err = capsys.readouterr().err
    assert "unknown setting(s) episods" in err and "episodes" in err and len(err.strip().splitlines()) == 1
    assert main(["collect", "--config-file", str(tmp_path / "missing.yaml")]) == 2
    assert "cannot read the config file" in capsys.readouterr().err


def test_the_train_preset_option_is_not_read_as_a_config_file(capsys):
    args = ["train", "--config", "tiny", "--data", "d", "--out", "o", "--print-config"]
    assert main(args) == 0  # --config is the preset, not an abbreviation of --config-file
    printed = json.loads(capsys.readouterr().out)
    assert printed["config"] == "tiny" and "config_file" not in printed
