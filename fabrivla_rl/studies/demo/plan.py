"""What the demo runs: its request (every setting, with the defaults the command uses)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from fabrivla_rl.artifacts import REFERENCE_POLICY, resolve
from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.options import setting

#: The closed-loop perturbation of the default demo: two stacked conditions of the stress study, mild
#: enough that some episodes still succeed (brightness@0.6 failed every episode of the first reference policy).
DEFAULT_PERTURBATION = "state-noise@0.05+displace@15:0.05:0.0"


#: MT10 tasks on which the reference policy both succeeds and fails (its reach fails: a few-pixel goal;
#: pick-place, 0 / 20 in the 80-episode run of reference v3, only ran the horizon out).
DEFAULT_TASKS = "push-v3,window-open-v3,door-open-v3"


#: The demo's closed-loop horizon (control steps): every success of reference v3's 80 demo episodes
#: (clean and perturbed) came by step 151, so episodes past 200 only measure a failure more slowly.
DEFAULT_MAX_STEPS = 200


#: The head candidates of the demo's design stage (the study's full grid is 16 candidates).
DEMO_GRID = {
    "transformer": {"standardize": [False], "sigma_min": [1e-2], "width": [128]},
    "mlp": {"standardize": [False], "sigma_min": [1e-2], "mlp_hidden": [256]},
}


@dataclass
class DemoRequest:
    """What the demo runs; every field is also a ``fabrivla-rl demo`` option (:mod:`fabrivla_rl.options`).

    Examples:
        >>> DemoRequest(out="runs/demo", episodes=4).workers
        2
    """

    out: str = field(default="runs/demo", metadata=setting("demo directory (created, or resumed)"))
    tasks: str = field(default=DEFAULT_TASKS, metadata=setting("MT50 tasks"))
    train: bool = field(
        default=False,
        metadata=setting("train a short policy on the demonstrations instead of using the committed reference policy"),
    )
    policy: str = field(default=REFERENCE_POLICY, metadata=setting("the checkpoint to use without --train"))
    config: str = field(default="small", metadata=setting("with --train: paper, small or tiny"))
    train_steps: int = field(default=1500, metadata=setting("with --train: optimiser steps"))
    demo_episodes: int = field(default=10, metadata=setting("train-split demonstrations per task (with --train)"))
    heldout_episodes: int = field(default=2, metadata=setting("dev-split demonstrations per task: the held-out error"))
    scale_fit: int = field(default=30, metadata=setting("expert-state decisions per task for the scale head"))
    dev: int = field(default=10, metadata=setting("expert-state decisions per task for the head design"))
    calibration: int = field(default=30, metadata=setting("expert-state decisions per task for the calibration"))
    test: int = field(default=15, metadata=setting("expert-state decisions per task for the coverage test"))
    alpha: float = field(default=0.1, metadata=setting("target miscoverage"))
    episodes: int = field(default=4, metadata=setting("closed-loop episodes per task and condition"))
    max_steps: int = field(default=DEFAULT_MAX_STEPS, metadata=setting("closed-loop episode horizon in control steps"))
    on_policy_episodes: int = field(
        default=8,
        metadata=setting(
            "closed-loop episodes per task for the on-policy calibration and as many for its test, each stopped "
            "at its drawn decision"
        ),
    )
    on_policy_window: int = field(
        default=8, metadata=setting("the on-policy drawn decision's range K: D ~ U{0..K-1}", metavar="K")
    )
    perturbation: str = field(
        default=DEFAULT_PERTURBATION, metadata=setting("the stacked perturbation of the closed loop")
    )
    image_size: int = field(default=112, metadata=setting("camera frame size"))
    workers: int = field(default=2, metadata=setting("parallel worker processes"))
    videos: int = field(
        default=2,
        metadata=setting(
            "episodes at each end of the risk ranking replayed by seed with a control-rate video (0: none)"
        ),
    )

    def __post_init__(self):
        from fabrivla_rl.envs.conditions import check_condition

        check_condition(self.perturbation)
        if self.perturbation == "nominal":
            raise ConfigurationError(
                "perturbation must be a perturbation (e.g. brightness@0.6), not 'nominal'", settings=("perturbation",)
            )
        for name in (
            "demo_episodes",
            "heldout_episodes",
            "scale_fit",
            "dev",
            "calibration",
            "test",
            "episodes",
            "max_steps",
            "on_policy_episodes",
            "on_policy_window",
        ):
            if getattr(self, name) < 1:
                raise ConfigurationError(f"{name} must be >= 1", settings=(name,))
        if self.videos < 0:
            raise ConfigurationError("videos must be >= 0", settings=("videos",))
        from fabrivla_rl.policies.jcac.conformal import min_calibration_size

        least = min_calibration_size(self.alpha)
        if min(self.dev, self.calibration) < least:
            raise ConfigurationError(
                f"dev and calibration need at least {least} decisions per task at alpha="
                f"{self.alpha} (a conformal quantile of fewer is infinite)",
                settings=("dev", "calibration"),
            )
        if not self.train and not Path(resolve(self.policy), "config.json").exists():
            raise ConfigurationError(
                f"{self.policy} is not a policy checkpoint (give one with policy, or set train to have one trained)",
                settings=("policy", "train"),
            )

    def paths(self) -> dict[str, Path]:
        out = Path(self.out)
        return {
            "demos": out / "demos",
            "policy_run": out / "policy",
            "jcac": out / "jcac",
            "decisions": out / "decisions",
            "closed_loop": out / "closed_loop",
            "on_policy": out / "on_policy",
            "replays": out / "replays",
            "report": out / "report",
            "stage_times": out / "stage_times.json",
        }
