"""LeRobot v3.0 datasets, both ways: export demonstrations and run buffers, import anyone's demonstrations.

LeRobot's format is the common currency of open VLA datasets (the Hugging Face Hub, LeRobot's
training scripts, its visualiser), so this project's data leaves in it and outside data comes
in through it. One module per job:

- :mod:`~fabrivla_rl.data.lerobot.layout`: the format (paths, ``info.json``, feature specs,
  Arrow columns), with the LeRobot source files it follows;
- :mod:`~fabrivla_rl.data.lerobot.writer`: writing a dataset episode by episode;
- :mod:`~fabrivla_rl.data.lerobot.export`: a :class:`~fabrivla_rl.data.demo_dataset.DemoDataset`
  (one frame per control step) or a :class:`~fabrivla_rl.data.run_buffer.RunBuffer` (one frame
  per decision, with JCAC's radii) as a LeRobot dataset;
- :mod:`~fabrivla_rl.data.lerobot.importer`: a LeRobot dataset as a ``DemoDataset`` that
  training and JCAC read unchanged;
- :mod:`~fabrivla_rl.data.lerobot.images`, :mod:`~fabrivla_rl.data.lerobot.stats`: PNG cells
  and ``stats.json``.

Cameras are ``image`` features (PNG bytes in the parquet files), never videos. Names load on
first use (pyarrow is imported only then).

Examples:
    >>> from fabrivla_rl.data.lerobot import export_lerobot, import_lerobot
    >>> export_lerobot("runs/demos", "runs/demos_lerobot")["codebase_version"]
    'v3.0'
"""

from fabrivla_rl._lazy import lazy_getattr

_LAZY = {
    "export_demo_dataset": "fabrivla_rl.data.lerobot.export",
    "export_run_buffer": "fabrivla_rl.data.lerobot.export",
    "export_lerobot": "fabrivla_rl.data.lerobot.export",
    "source_kind": "fabrivla_rl.data.lerobot.export",
    "import_lerobot": "fabrivla_rl.data.lerobot.importer",
    "parse_key_map": "fabrivla_rl.data.lerobot.importer",
    "LeRobotWriter": "fabrivla_rl.data.lerobot.writer",
}

__getattr__ = lazy_getattr(__name__, _LAZY)

__all__ = sorted(_LAZY)
