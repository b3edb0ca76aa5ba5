"""Every ``fabrivla-rl`` command shown in a fenced shell block of the README or the docs names a
subcommand and flags the parser has, so the documented syntax cannot drift from the CLI."""

import argparse
import re
import shlex
from pathlib import Path

import pytest

from fabrivla_rl.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
SHELL = ("bash", "sh", "shell", "console")


def shell_blocks(page: Path):
    """(line number, command) for each logical line of the page's shell blocks (continuations joined);
    in a block without a language (a transcript), the ``$ `` lines."""
    inside, language, pending, start = False, "", "", 0
    for number, line in enumerate(page.read_text().splitlines(), 1):
        if line.startswith("```"):
            inside, language = not inside, line[3:].strip()
            continue
        if not inside or language not in (*SHELL, ""):
            continue
        if language == "" and not pending:
            if not line.startswith("$ "):
                continue
            line = line[2:]
        if not pending:
            start = number
        pending += line.rstrip("\\") + " "
        if not line.endswith("\\"):
            yield start, pending
            pending = ""


def calls_in(page: Path):
    """(page:line, argv after ``fabrivla-rl``) for each fabrivla-rl call in the page's shell blocks."""
    for number, command in shell_blocks(page):
        for part in re.split(r"&&|\|\||;|\|", command.split(" #")[0]):
            try:
                tokens = shlex.split(part)
            except ValueError:
                tokens = part.split()
            for i, token in enumerate(tokens):
                if token.endswith("fabrivla-rl"):
                    yield (
                        f"{page.relative_to(ROOT) if page.is_relative_to(ROOT) else page.name}:{number}",
                        tokens[i + 1 :],
                    )
                    break


def subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


CALLS = [call for page in PAGES for call in calls_in(page)]


def test_the_docs_show_commands():
    assert len(CALLS) >= 20, "the fenced-block parser found too few fabrivla-rl commands"


def check_call(where, argv):
    commands = subparsers(build_parser())
    assert argv, f"{where}: fabrivla-rl without a subcommand"
    name, rest = argv[0], argv[1:]
    if name in ("-h", "--help"):
        return
    assert name in commands, f"{where}: no subcommand {name!r}"
    parser = commands[name]
    known = set(parser._option_string_actions)
    flags = [t.split("=")[0] for t in rest if t.startswith("-") and not re.fullmatch(r"-[0-9.]+", t)]
    unknown = [f for f in flags if f not in known]
    assert not unknown, f"{where}: fabrivla-rl {name} has no {', '.join(unknown)}"
    choices = next((a.choices for a in parser._actions if a.choices and not a.option_strings), None)
    positionals = [t for t in rest if not t.startswith("-")]
    if choices and positionals and name == "study":
        assert positionals[0] in choices, f"{where}: fabrivla-rl study has no {positionals[0]!r}"


@pytest.mark.parametrize("where,argv", CALLS, ids=[w for w, _ in CALLS])
def test_documented_command_exists(where, argv):
    check_call(where, argv)


def test_the_check_catches_a_wrong_flag_and_a_wrong_subcommand(tmp_path):
    page = tmp_path / "page.md"
    page.write_text(
        "```bash\n.venv/bin/fabrivla-rl train --data d \\\n  --no-such-flag 3\n```\n"
        "```\n$ fabrivla-rl trian --out x\nfabrivla-rl: error: invalid choice\n```\n"
    )
    (_, wrong_flag), (_, wrong_name) = calls_in(page)
    with pytest.raises(AssertionError, match="has no --no-such-flag"):
        check_call("page", wrong_flag)
    with pytest.raises(AssertionError, match="no subcommand 'trian'"):
        check_call("page", wrong_name)


def test_ci_runs_the_readmes_two_commands_in_order_exactly_as_written():
    """CI takes a newcomer's path: the main job, then the tests in the same checkout (a user's runs/demo
    then lies beside the committed results, which once failed the tests and no CI run saw it)."""
    readme = ROOT / "README.md"
    first_two = [command.strip() for _, command in list(shell_blocks(readme))[:2]]
    ci = [ln.strip() for ln in (ROOT / ".ci" / "run").read_text().splitlines()]
    ran = [ln for ln in ci if ln and not ln.startswith(("#", "set ", "cd "))]
    assert first_two[0].endswith("fabrivla-rl demo") and "pytest" in first_two[1]
    assert ran == first_two
