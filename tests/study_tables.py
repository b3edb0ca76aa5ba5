"""What every study test checks of its compact tables: the headline figures recompute from them
with pandas alone, and two of its episodes re-collect as they hold them (``reproduce --check``)."""

import json

from fabrivla_rl.reproduce import headlines
from fabrivla_rl.reproduce.recollect import pick, recollect_study


def assert_headlines_recompute(out, kind: str) -> None:
    report_file, check = headlines.CHECKS[kind]
    assert check(out, json.loads((out / report_file).read_text())) == []


def assert_two_episodes_recollect(out) -> None:
    assert len(pick(out)[0]) == 2  # two episodes of its runs, collected again from their tables' settings
    assert recollect_study(out)[0] == []
