"""Build the policy a collection runs from its description (``"expert"``, ``"random"`` or a checkpoint).

Options that do not apply to a policy are refused, never ignored: a checkpoint samples its
own noise (``noise_std``) and sees the cameras it was trained on (``cameras``); its H_e
can be changed (``n_exec``, 1..H), and then the policy's fingerprint changes with it, so
a JCAC calibration made at another H_e is refused.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from fabrivla_rl.envs.suite import DEFAULT_SUITE
from fabrivla_rl.errors import ConfigurationError, DataError


@dataclass
class LoadedPolicy:
    module: object  # a TensorDict module: reads one observation per row, writes the prefix
    label: str
    suite: str
    n_exec: int
    cameras: tuple[str, ...]
    per_query_s: float  # rough cost of one query on this CPU, for run-time estimates
    fingerprint: str  # identity of the policy as queried (config + weights + H_e); JCAC checks it
    factory: PolicySpec | None = None  # rebuilds the module in worker processes (None: pickle it)
    integration_steps: int | None = None  # N Euler steps of a flow-matching policy
    render_preset: str | None = None  # the frames a learned policy was trained on (None: any)


@dataclass(frozen=True)
class PolicySpec:
    """A picklable recipe for the policy module, for workers that must build their own copy."""

    spec: str
    suite: str | None = None
    n_exec: int | None = None
    noise_std: float | None = None
    cameras: tuple[str, ...] | None = None
    jcac: str | None = None

    def __call__(self):
        import fabrivla_rl  # noqa: F401

        return load_collection_policy(
            self.spec,
            suite=self.suite,
            n_exec=self.n_exec,
            noise_std=self.noise_std,
            cameras=self.cameras,
            jcac=self.jcac,
        ).module


def load_collection_policy(
    spec: str,
    *,
    suite: str | None = None,
    n_exec: int | None = None,
    noise_std: float | None = None,
    cameras=None,
    jcac: str | None = None,
) -> LoadedPolicy:
    """``spec``: ``"expert"`` (the suite's scripted expert + seeded noise), ``"random"`` (seeded uniform
    prefixes, for suites without an expert) or a FabriVLA checkpoint.

    ``None`` options take the policy's own values (the suite's H_e and cameras and noise
    0.1 for the expert; the checkpoint's config otherwise). ``jcac``: a calibration artifact
    (JSON) whose ``head`` names the scale head directory; it must have been fitted on this
    policy (same fingerprint); the JCAC module is appended after the policy.
    """
    if spec == "expert":
        loaded = _expert(suite or DEFAULT_SUITE, n_exec, noise_std, cameras)
    elif spec == "random":
        loaded = _random(suite or DEFAULT_SUITE, n_exec, noise_std, cameras)
    else:
        loaded = _checkpoint(spec, suite, n_exec, noise_std, cameras, jcac)
    if jcac:
        loaded.module = _with_jcac(loaded.module, jcac, loaded.fingerprint)
        loaded.label += f" + JCAC {jcac}"
    return loaded


def _suite_defaults(suite: str, n_exec, cameras) -> tuple[int, tuple[str, ...]]:
    """``(n_exec, cameras)`` with the suite's H_e and cameras where not given (the built-in policies)."""
    from fabrivla_rl.envs.suite import get_suite

    table = get_suite(suite)
    return (
        table.embodiment.n_exec if n_exec is None else int(n_exec),
        table.cameras if cameras is None else tuple(cameras),
    )


def _expert(suite: str, n_exec, noise_std, cameras) -> LoadedPolicy:
    from fabrivla_rl.policies.noisy_expert import NoisyExpertPolicy

    n_exec, cameras = _suite_defaults(suite, n_exec, cameras)
    noise_std = 0.1 if noise_std is None else float(noise_std)
    policy = NoisyExpertPolicy(suite, n_exec, noise_std)
    label = f"scripted expert + N(0, {noise_std:g}²) noise, H_e={n_exec}"
    return LoadedPolicy(policy, label, suite, n_exec, cameras, 0.001, policy.fingerprint())


def _random(suite: str, n_exec, noise_std, cameras) -> LoadedPolicy:
    from fabrivla_rl.policies.random_chunks import RandomChunkPolicy

    if noise_std is not None:
        raise ConfigurationError("--noise-std applies to the scripted expert only; the random policy has none")
    n_exec, cameras = _suite_defaults(suite, n_exec, cameras)
    policy = RandomChunkPolicy(suite, n_exec)
    return LoadedPolicy(
        policy, f"uniform random prefixes, H_e={n_exec}", suite, n_exec, cameras, 0.0005, policy.fingerprint()
    )


def _checkpoint(spec: str, suite, n_exec, noise_std, cameras, jcac) -> LoadedPolicy:
    from fabrivla_rl.policies.fabrivla import FabriVLAPolicy, checkpoint_fingerprint, load_policy
    from fabrivla_rl.policies.fabrivla.tokenizer import load_tokenizer

    if not Path(spec).is_dir():
        raise ConfigurationError(
            f"--policy must be 'expert', 'random' or a checkpoint directory; {spec} is not a FabriVLA checkpoint"
        )
    if noise_std is not None:
        raise ConfigurationError("--noise-std applies to the scripted expert only; a checkpoint samples its own noise")
    from fabrivla_rl.policies.device import default_device

    model = load_policy(spec).to(default_device())
    cfg = model.config
    if cameras is not None and tuple(cameras) != tuple(cfg.cameras):
        raise ConfigurationError(
            f"{spec} was trained on cameras {list(cfg.cameras)}; it cannot run on {list(cameras)} (leave --cameras out)"
        )
    if suite is not None and suite != cfg.suite:
        raise ConfigurationError(f"{spec} was trained for suite {cfg.suite}, not {suite}")
    policy = FabriVLAPolicy(model, load_tokenizer(Path(spec) / "tokenizer"), n_exec=n_exec)
    fingerprint = checkpoint_fingerprint(spec, policy.n_exec)
    # transformers models carry local hooks that do not pickle: workers rebuild the policy
    factory = PolicySpec(spec, n_exec=n_exec, jcac=jcac)
    return LoadedPolicy(
        policy,
        f"FabriVLA {spec}",
        cfg.suite,
        policy.n_exec,
        tuple(cfg.cameras),
        0.15,
        fingerprint,
        factory,
        integration_steps=cfg.euler_steps,
        render_preset=cfg.render_preset,
    )


def jcac_head_dir(artifact: str, calibration) -> Path:
    """The scale head directory an artifact names (as written, else ``heads/<name>`` beside it)."""
    head_dir = Path(calibration.head)
    if not head_dir.is_absolute() and not head_dir.exists():
        head_dir = Path(artifact).parent / "heads" / head_dir.name
    if not head_dir.exists():
        raise DataError(f"{artifact} names the scale head {calibration.head}, which does not exist")
    return head_dir


def load_jcac(artifact: str, fingerprint: str):
    """``(head, calibration, head_dir)`` of a JCAC artifact fitted on the policy ``fingerprint``."""
    from fabrivla_rl.policies.jcac import Calibration, load_head

    calibration = Calibration.load(artifact)
    calibration.check_policy(fingerprint, artifact)
    head_dir = jcac_head_dir(artifact, calibration)
    from fabrivla_rl.policies.device import default_device

    head, _ = load_head(head_dir)
    return head.to(default_device()), calibration, head_dir


def _with_jcac(policy, artifact: str, fingerprint: str):
    from tensordict.nn import TensorDictSequential

    from fabrivla_rl.policies.jcac import JCACModule

    head, calibration, _ = load_jcac(artifact, fingerprint)
    return TensorDictSequential(policy, JCACModule(head, calibration))
