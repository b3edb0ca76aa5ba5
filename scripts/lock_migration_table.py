"""Write artifacts/lock_migration.json: every committed lock's plan fingerprint, old (path rule) -> new (content rule).

The locks themselves were moved by ``fabrivla-rl study declare PLAN`` (which verifies each one
under the old rule first); this table collects what each move did, for the test that checks it
(tests/pipelines/test_committed_locks.py) and for a reader who meets an old fingerprint.

    .venv/bin/python scripts/lock_migration_table.py
"""

import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    table = {}
    for lock_path in sorted((ROOT / "artifacts").glob("*/lock.json")):
        migration = json.loads(lock_path.read_text()).get("migration")
        if migration:
            table[lock_path.parent.name] = {
                "old": migration["plan"]["from"],
                "new": migration["plan"]["to"],
                "added": migration["added"],
            }
    out = ROOT / "artifacts" / "lock_migration.json"
    rule = "plan fingerprints: paths included (old) -> settings only, paths locked by content (new)"
    out.write_text(json.dumps({"rule": rule, "locks": table}, indent=2) + "\n")
    print(f"{len(table)} locks -> {out}")


if __name__ == "__main__":
    main()
