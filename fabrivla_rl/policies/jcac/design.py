"""A frozen scale-head design: every choice of the heads, fixed before calibration and test exist.

A study is only honest if nothing about the heads is chosen after looking at the
calibration or test decisions. :class:`HeadDesign` records the configuration of each head
kind, the fitting hyperparameters and what they were selected on (scale-fit and dev
only), with a fingerprint over the choices; the study records the fingerprint in its
calibration and test decisions and in its report, and :meth:`HeadDesign.load` refuses a
design edited after it was frozen.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

from fabrivla_rl.errors import DataError
from fabrivla_rl.policies.jcac.heads import ScaleHeadConfig

DESIGN_VERSION = 1


@dataclass(frozen=True)
class HeadDesign:
    """Head configurations per kind (``transformer``, ``mlp``, ``global``) and their fit settings.

    Examples:
        >>> design = HeadDesign({"transformer": {"width": 64}}, {"epochs": 100}, alpha=0.1)
        >>> design.config("transformer", ScaleHeadConfig(context_dim=128)).width
        64
        >>> len(design.fingerprint())
        16
    """

    heads: dict  # kind -> ScaleHeadConfig fields that differ from the study's base config
    fit: dict  # keyword arguments of fit_scale_head (epochs, lr, batch_size, patience, weight_decay, seed)
    alpha: float
    selection: dict = field(default_factory=dict)  # what the choice was made on, and every candidate's score

    def fingerprint(self) -> str:
        """A digest of the choices (not of the selection record)."""
        payload = json.dumps({"heads": self.heads, "fit": self.fit, "alpha": self.alpha}, sort_keys=True)
        return hashlib.sha256(payload.encode()).hexdigest()[:16]

    def config(self, kind: str, base: ScaleHeadConfig) -> ScaleHeadConfig:
        """The study's base config (data dimensions) with this design's choices for ``kind``."""
        return ScaleHeadConfig(**{**asdict(base), **self.heads.get(kind, {}), "kind": kind})

    def save(self, path: str | Path) -> None:
        record = {"version": DESIGN_VERSION, "fingerprint": self.fingerprint(), **asdict(self)}
        Path(path).write_text(json.dumps(record, indent=2))

    @classmethod
    def load(cls, path: str | Path) -> HeadDesign:
        try:
            record = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise DataError(f"cannot read the head design {path}: {err}") from err
        if record.get("version") != DESIGN_VERSION:
            raise DataError(f"{path}: head design version {record.get('version')}, expected {DESIGN_VERSION}")
        design = cls(record["heads"], record["fit"], record["alpha"], record.get("selection", {}))
        if design.fingerprint() != record.get("fingerprint"):
            raise DataError(
                f"{path} was edited after it was frozen (its fingerprint no longer matches its choices); "
                "select the design again from scale-fit and dev"
            )
        return design
