"""One folder per suite; each exposes a :class:`~fabrivla_rl.envs.suite.Suite` named ``SUITE``.

Importing a suite folder loads only its task table; the simulator is imported when an env
or expert is built.
"""
