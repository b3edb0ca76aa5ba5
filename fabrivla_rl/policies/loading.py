"""Build the policy a collection runs from its command-line description."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from fabrivla_rl.errors import ConfigurationError, DataError


@dataclass
class LoadedPolicy:
    module: object  # a TensorDict module: reads one observation per row, writes the prefix
    label: str
    n_exec: int
    cameras: tuple[str, ...]
    per_query_s: float  # rough cost of one query on this CPU, for run-time estimates
    factory: "PolicySpec | None" = None  # rebuilds the module in worker processes (None: pickle it)


@dataclass(frozen=True)
class PolicySpec:
    """A picklable recipe for the policy module, for workers that must build their own copy."""

    spec: str
    n_exec: int = 5
    noise_std: float = 0.1
    cameras: tuple[str, ...] = ("corner2",)
    jcac: str | None = None

    def __call__(self):
        import fabrivla_rl  # noqa: F401

        return load_collection_policy(self.spec, n_exec=self.n_exec, noise_std=self.noise_std,
                                      cameras=self.cameras, jcac=self.jcac).module  # fmt: skip


def load_collection_policy(spec: str, *, n_exec: int = 5, noise_std: float = 0.1, cameras=("corner2",),
                           jcac: str | None = None) -> LoadedPolicy:  # fmt: skip
    """``spec``: ``"expert"`` (scripted expert + seeded noise) or a FabriVLA checkpoint directory.

    ``jcac``: a calibration artifact (JSON) whose ``head`` names the scale head directory;
    the JCAC module is appended after the policy.
    """
    if spec == "expert":
        from fabrivla_rl.policies.experts import NoisyExpertPolicy

        label = f"scripted expert + N(0, {noise_std:g}²) noise, H_e={n_exec}"
        loaded = LoadedPolicy(NoisyExpertPolicy(n_exec, noise_std), label, n_exec, tuple(cameras), 0.001)
    else:
        from fabrivla_rl.policies.fabrivla import FabriVLAPolicy, load_policy
        from fabrivla_rl.policies.fabrivla.tokenizer import load_tokenizer

        if not Path(spec).is_dir():
            raise ConfigurationError(f"--policy must be 'expert' or a checkpoint directory; {spec} is neither")
        model = load_policy(spec)
        policy = FabriVLAPolicy(model, load_tokenizer(Path(spec) / "tokenizer"))
        cfg = model.config
        # transformers models carry local hooks that do not pickle: workers rebuild the policy
        factory = PolicySpec(spec, jcac=jcac)
        loaded = LoadedPolicy(policy, f"FabriVLA {spec}", cfg.n_exec, tuple(cfg.cameras), 0.15, factory)
    if jcac:
        loaded.module = _with_jcac(loaded.module, jcac)
        loaded.label += f" + JCAC {jcac}"
    return loaded


def _with_jcac(policy, artifact: str):
    from tensordict.nn import TensorDictSequential

    from fabrivla_rl.policies.jcac import Calibration, JCACModule, load_head

    calibration = Calibration.load(artifact)
    head_dir = Path(calibration.head)
    if not head_dir.is_absolute() and not head_dir.exists():
        head_dir = Path(artifact).parent / "heads" / head_dir.name
    if not head_dir.exists():
        raise DataError(f"{artifact} names the scale head {calibration.head}, which does not exist")
    head, _ = load_head(head_dir)
    return TensorDictSequential(policy, JCACModule(head, calibration))
