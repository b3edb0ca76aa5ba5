"""Studies, one package each: its plan, its run and its report (``studies/<name>/``).

The declared ones (plan file -> lock -> resumable runs -> report) share
:mod:`fabrivla_rl.studies.declared`: the plan base, the fingerprints, the lock and the one
registry of study kinds the CLI reads. ``review_page`` is the episode review page several
studies write.
"""
