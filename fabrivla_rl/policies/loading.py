"""Build the policy a collection runs from its description: a built-in name, a checkpoint or a factory.

A policy is named (``--policy``, a plan's ``policy``) by one of

- a built-in name in :data:`BUILT_IN_POLICIES` (``expert``, ``random``);
- a FabriVLA or TinyVLA checkpoint directory (``fabrivla-rl train [--policy-class tinyvla]``
  writes one), or a committed one named ``artifact:NAME`` (:mod:`fabrivla_rl.artifacts`; e.g. ``artifact:reference_policy_v3/checkpoint``);
- ``ws://HOST:PORT``: a policy served by ``fabrivla-rl serve`` (:mod:`fabrivla_rl.serving.remote`);
- ``package.module:factory``: any callable ``factory(*, suite, n_exec, noise_std, cameras)``
  returning a :class:`LoadedPolicy` (``None`` arguments: the policy's own values; options that
  do not apply are refused with a :class:`~fabrivla_rl.errors.ConfigurationError`). Workers
  rebuild it by importing the same name, so the module must be importable there.

The :class:`LoadedPolicy` contract: ``module`` is a TensorDict module that reads the canonical
observation keys (one row per environment, or one observation) and writes ``action`` (the
executed prefix, ``(H_e, d)``) and, for JCAC, ``("policy_query", "context")`` and
``("policy_query", "state")``; ``fingerprint`` changes whenever the weights, H_e or anything
else that changes the queried output does (JCAC refuses a calibration fitted under another).

Options that do not apply to a policy are refused, never ignored: a checkpoint samples its
own noise (``noise_std``) and sees the cameras it was trained on (``cameras``); its H_e
can be changed (``n_exec``, 1..H), and then the policy's fingerprint changes with it, so
a JCAC calibration made at another H_e is refused.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from fabrivla_rl.artifacts import is_artifact, resolve
from fabrivla_rl.envs.suite import DEFAULT_SUITE, load_reference
from fabrivla_rl.errors import ConfigurationError, DataError

#: The policies named by a word; the values are ``module:factory`` references like any other.
BUILT_IN_POLICIES = {
    "expert": "fabrivla_rl.policies.loading:expert_policy",
    "random": "fabrivla_rl.policies.loading:random_policy",
}
_FACTORY = re.compile(r"[A-Za-z_][\w.]*:[A-Za-z_]\w*")


@dataclass
class LoadedPolicy:
    """A policy ready for the collectors, with what they and JCAC need to know about it.

    Examples:
        >>> loaded = load_collection_policy("expert", suite="mt50")
        >>> loaded.n_exec, loaded.fingerprint.startswith("expert")
        (5, True)
    """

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
    learned: bool = False  # a trained checkpoint (FabriVLA or TinyVLA): its context feeds JCAC's heads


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
    """The policy ``spec`` names (see the module docstring), optionally with a JCAC set attached.

    ``None`` options take the policy's own values (the suite's H_e and cameras and noise
    0.1 for the expert; the checkpoint's config otherwise). ``jcac``: a calibration artifact
    (JSON) whose ``head`` names the scale head directory; it must have been fitted on this
    policy (same fingerprint); the JCAC module is appended after the policy.
    """
    factory = policy_factory(spec)
    if spec.startswith(("ws://", "wss://")):  # a running `fabrivla-rl serve` (its module is in the serving layer)
        remote = load_reference("fabrivla_rl.serving.remote:remote_policy", "remote policy")
        loaded = remote(spec, suite=suite, n_exec=n_exec, noise_std=noise_std, cameras=cameras)
        loaded.factory = PolicySpec(spec, suite=suite, n_exec=n_exec, noise_std=noise_std, cameras=cameras, jcac=jcac)
    elif factory is None:
        loaded = _checkpoint(spec, suite, n_exec, noise_std, cameras, jcac)
    else:
        loaded = factory(suite=suite, n_exec=n_exec, noise_std=noise_std, cameras=cameras)
        if not isinstance(loaded, LoadedPolicy):
            raise ConfigurationError(f"the policy factory {spec} returned {type(loaded).__name__}, not a LoadedPolicy")
        if loaded.factory is None and spec not in BUILT_IN_POLICIES:  # workers import it again
            loaded.factory = PolicySpec(
                spec, suite=suite, n_exec=n_exec, noise_std=noise_std, cameras=cameras, jcac=jcac
            )
    if jcac:
        loaded.module = _with_jcac(loaded.module, jcac, loaded.fingerprint)
        loaded.label += f" + JCAC {jcac}"
    return loaded


_EXPERT_LABEL = re.compile(r"scripted expert \+ N\(0, (?P<std>[\d.e+-]+)²\) noise, H_e=\d+")


def policy_from_label(label: str) -> dict | None:
    """The :func:`load_collection_policy` arguments a run's policy label was made from (``None``: not known).

    A run records its policy by label (``run.json``); re-collecting one of its episodes
    (``fabrivla-rl reproduce --check``) loads the policy again from it.

    Examples:
        >>> policy_from_label("FabriVLA artifact:reference_policy_v3/checkpoint + JCAC cal.json")
        {'spec': 'artifact:reference_policy_v3/checkpoint', 'jcac': 'cal.json'}
        >>> policy_from_label("scripted expert + N(0, 0.1²) noise, H_e=5")
        {'spec': 'expert', 'noise_std': 0.1}
        >>> policy_from_label("served by ws://127.0.0.1:8000 (FabriVLA ckpt with JCAC a.json) + JCAC b.json") is None
        True
    """
    if label.startswith("served by "):  # a policy server: what it served is not on this machine's record
        return None
    head, _, jcac = label.partition(" + JCAC ")
    found = {"jcac": jcac} if jcac else {}
    expert = _EXPERT_LABEL.fullmatch(head)
    if expert:
        return {"spec": "expert", "noise_std": float(expert["std"])} | found
    name, _, spec = head.partition(" ")
    if name in ("FabriVLA", "TinyVLA") and spec:
        return {"spec": spec} | found
    if head and " " not in head and (is_artifact(head) or Path(head).is_dir()):  # a bare checkpoint path
        return {"spec": head} | found
    return None


def policy_factory(spec: str):
    """The factory a built-in name or a ``package.module:factory`` spec names; ``None`` for a checkpoint path."""
    if spec in BUILT_IN_POLICIES:
        return load_reference(BUILT_IN_POLICIES[spec], "policy factory")
    if is_artifact(spec) or spec.startswith(("ws://", "wss://")):  # a committed checkpoint, or a policy server
        return None
    if _FACTORY.fullmatch(spec) and not Path(spec).exists():
        return load_reference(spec, "policy factory")
    return None


def _suite_defaults(suite: str, n_exec, cameras) -> tuple[int, tuple[str, ...]]:
    """``(n_exec, cameras)`` with the suite's H_e and cameras where not given (the built-in policies)."""
    from fabrivla_rl.envs.suite import get_suite

    table = get_suite(suite)
    return (
        table.embodiment.n_exec if n_exec is None else int(n_exec),
        table.cameras if cameras is None else tuple(cameras),
    )


def expert_policy(*, suite=None, n_exec=None, noise_std=None, cameras=None) -> LoadedPolicy:
    """The suite's scripted expert with seeded Gaussian noise (0.1 unless given)."""
    from fabrivla_rl.policies.noisy_expert import NoisyExpertPolicy

    suite = suite or DEFAULT_SUITE
    n_exec, cameras = _suite_defaults(suite, n_exec, cameras)
    noise_std = 0.1 if noise_std is None else float(noise_std)
    policy = NoisyExpertPolicy(suite, n_exec, noise_std)
    label = f"scripted expert + N(0, {noise_std:g}²) noise, H_e={n_exec}"
    return LoadedPolicy(policy, label, suite, n_exec, cameras, 0.001, policy.fingerprint())


def random_policy(*, suite=None, n_exec=None, noise_std=None, cameras=None) -> LoadedPolicy:
    """Seeded uniform prefixes (for suites without an expert, and scale-head plumbing)."""
    from fabrivla_rl.policies.random_chunks import RandomChunkPolicy

    suite = suite or DEFAULT_SUITE
    if noise_std is not None:
        raise ConfigurationError(
            "noise_std applies to the scripted expert only; the random policy has none", settings=("noise_std",)
        )
    n_exec, cameras = _suite_defaults(suite, n_exec, cameras)
    policy = RandomChunkPolicy(suite, n_exec)
    return LoadedPolicy(
        policy, f"uniform random prefixes, H_e={n_exec}", suite, n_exec, cameras, 0.0005, policy.fingerprint()
    )


def _checkpoint(spec: str, suite, n_exec, noise_std, cameras, jcac) -> LoadedPolicy:
    from fabrivla_rl.policies.fabrivla import FabriVLAPolicy, checkpoint_fingerprint, load_policy
    from fabrivla_rl.policies.fabrivla.tokenizer import load_tokenizer

    path = resolve(spec)  # a directory, or a committed artifact:NAME (one line naming it when missing)
    if not path.is_dir():
        raise ConfigurationError(
            f"--policy must be one of {', '.join(repr(k) for k in BUILT_IN_POLICIES)}, a FabriVLA checkpoint "
            f"directory (or artifact:NAME) or a 'package.module:factory'; {spec} is none of them"
        )
    if noise_std is not None:
        raise ConfigurationError(
            "noise_std applies to the scripted expert only; a checkpoint samples its own noise", settings=("noise_std",)
        )
    from fabrivla_rl.policies.tinyvla.checkpoint import is_tinyvla_checkpoint

    if is_tinyvla_checkpoint(path):
        return _tinyvla_checkpoint(spec, path, suite, n_exec, cameras, jcac)
    from fabrivla_rl.policies.device import default_device

    model = load_policy(path).to(default_device())
    cfg = model.config
    if cameras is not None and tuple(cameras) != tuple(cfg.cameras):
        raise ConfigurationError(
            f"{spec} was trained on cameras {list(cfg.cameras)}; it cannot run on {list(cameras)} (leave --cameras out)"
        )
    if suite is not None and suite != cfg.suite:
        raise ConfigurationError(f"{spec} was trained for suite {cfg.suite}, not {suite}")
    policy = FabriVLAPolicy(model, load_tokenizer(path / "tokenizer"), n_exec=n_exec)
    fingerprint = checkpoint_fingerprint(path, policy.n_exec)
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
        learned=True,
    )


def _tinyvla_checkpoint(spec: str, path: Path, suite, n_exec, cameras, jcac) -> LoadedPolicy:
    from fabrivla_rl.policies.tinyvla.checkpoint import load_tinyvla

    policy, cfg = load_tinyvla(path, n_exec)
    if cameras is not None and tuple(cameras) != cfg.cameras:
        raise ConfigurationError(
            f"{spec} was trained on cameras {list(cfg.cameras)}; it cannot run on {list(cameras)} (leave --cameras out)"
        )
    if suite is not None and suite != cfg.suite:
        raise ConfigurationError(f"{spec} was trained for suite {cfg.suite}, not {suite}")
    factory = PolicySpec(spec, n_exec=n_exec, jcac=jcac)  # the trunk hook does not pickle: workers rebuild it
    return loaded_tinyvla(
        policy, cfg.suite, f"TinyVLA {spec}", factory=factory, render_preset=cfg.render_preset, learned=True
    )


def loaded_tinyvla(policy, suite: str, label: str = "TinyVLA", **fields) -> LoadedPolicy:
    """A :class:`LoadedPolicy` of a :class:`~fabrivla_rl.policies.tinyvla.TinyVLAPolicy` (what collectors take)."""
    return LoadedPolicy(policy, label, suite, policy.n_exec, policy.cameras, 0.005, policy.fingerprint(), **fields)


def jcac_head_dir(artifact: str, calibration) -> Path:
    """The scale head directory an artifact names (relative to the artifact, as written, else ``heads/<name>`` beside it)."""
    head_dir = Path(calibration.head)
    if not head_dir.is_absolute() and not head_dir.exists():
        head_dir = Path(artifact).parent / "heads" / head_dir.name
    if not head_dir.exists():
        raise DataError(f"{artifact} names the scale head {calibration.head}, which does not exist")
    return head_dir


def jcac_digest(artifact: str, head_dir: Path) -> str:
    """A digest of the JCAC artifact and its scale head's files: what study locks and the policy server report."""
    import hashlib

    from fabrivla_rl.data.atomic import directory_digest

    h = hashlib.sha256(Path(artifact).read_bytes())
    h.update(directory_digest(head_dir).encode())
    return h.hexdigest()[:16]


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
