"""Every committed result regenerates from one command: the results manifest and ``fabrivla-rl reproduce``."""

from fabrivla_rl.reproduce.manifest import Entry, Manifest, content_digest
from fabrivla_rl.reproduce.run import adopt, check, check_run, dry_run, reproduce, status

__all__ = ["Entry", "Manifest", "adopt", "check", "check_run", "content_digest", "dry_run", "reproduce", "status"]
