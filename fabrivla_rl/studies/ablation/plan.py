"""The §5.4 component ablation: the full model against each variant without one component.

Every variant is trained with the same seeds on the same demonstrations (the keyed noise
scheme gives each seed the same batches and flow-matching noise whatever the
architecture), then evaluated on the same held-out samples (same sampling noise) and,
optionally, in closed loop on the same layouts and per-decision noise seeds, so every
comparison is paired. Resumable: a trained variant (its ``train.json``) is not retrained.

Examples:
    >>> plan = AblationPlan.load("artifacts/ablation_small/plan.json")
    >>> report = run_ablation(plan)          # trains, evaluates, writes ablation_report.{json,md,png}
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

from fabrivla_rl.errors import ConfigurationError

#: The variants and the architecture switches that make them (``full``: the paper's model).
VARIANTS = {"full": {}, "no_gated_sa": {"gated_self_attention": False}, "no_fusion": {"fusion": False}}


@dataclass
class AblationPlan:
    STUDY = "ablation"

    out: str
    data: str  # training demonstrations
    heldout: str  # held-out demonstrations: the paired prefix-error comparison
    config: str = "small"
    variants: tuple[str, ...] = ("full", "no_gated_sa", "no_fusion")
    seeds: tuple[int, ...] = (0,)
    steps: int | None = None  # None: the config's recipe
    batch_size: int | None = None
    lr: float | None = None
    eval_episodes: int = 0  # closed-loop episodes per trained task (eval split, in-process); 0: none
    runs: str | None = None  # where the trained variants go (checkpoints: not for artifacts/); default OUT/runs
    n_boot: int = 2000
    seed: int = 0  # of the bootstrap
    description: str = ""
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        self.variants, self.seeds = tuple(self.variants), tuple(int(s) for s in self.seeds)
        unknown = [v for v in self.variants if v not in VARIANTS]
        if unknown or "full" not in self.variants or len(self.variants) < 2:
            raise ConfigurationError(
                f"ablation variants must include 'full' and at least one of "
                f"{', '.join(v for v in VARIANTS if v != 'full')}; got {list(self.variants)}"
            )
        if not self.seeds:
            raise ConfigurationError("the ablation needs at least one training seed")

    @classmethod
    def load(cls, path: str | Path, data: dict | None = None) -> AblationPlan:
        from fabrivla_rl.studies.declared import read_plan_file

        data = dict(read_plan_file(path) if data is None else data)
        study = data.pop("study", cls.STUDY)
        if study != cls.STUDY:
            raise ConfigurationError(f"{path} declares a '{study}' study, not an '{cls.STUDY}' one")
        try:
            return cls(**data)
        except TypeError as err:
            raise ConfigurationError(f"{path}: {err}") from err

    def to_dict(self) -> dict:
        return {"study": self.STUDY} | asdict(self)

    def run_dir(self, variant: str, seed: int) -> Path:
        return Path(self.runs or Path(self.out) / "runs") / f"{variant}-seed{seed}"
