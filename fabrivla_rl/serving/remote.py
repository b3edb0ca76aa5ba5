"""``--policy ws://HOST:PORT``: the collectors query a running ``fabrivla-rl serve`` instead of a local module.

Each collector worker opens its own connection (the module pickles as its address only), sends
the batch it is given as one request (``batch_size``: the server runs it as one policy call, so
the numbers are a local policy's) and writes what a local policy writes — the
executed prefix, the query's context and state (so JCAC attached here works as on a local
policy), the server's JCAC outputs when it has a calibration — plus the round trip in
``("policy_query", "latency_s")``. A server that goes away ends the query with a one-line
:class:`~fabrivla_rl.errors.EnvError`; complete episodes are kept and a rerun resumes.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from fabrivla_rl import keys
from fabrivla_rl.errors import ConfigurationError, EnvError
from fabrivla_rl.serving import wire


class RemotePolicy(TensorDictModuleBase):
    """A TensorDict policy whose queries go to a policy server.

    Examples:
        >>> policy = RemotePolicy("ws://127.0.0.1:8000", {"suite": "tests.toy_suite:SUITE", "cameras": ["top"]})
        >>> policy.uri
        'ws://127.0.0.1:8000'
    """

    in_keys = [keys.IMAGE_KEY, keys.STATE_KEY, keys.INSTRUCTION_KEY, keys.PLAN_TASK_INDEX_KEY, keys.NOISE_SEED_KEY]
    out_keys = [keys.ACTION_KEY, keys.POLICY_CONTEXT_KEY, keys.POLICY_STATE_KEY]

    def __init__(self, uri: str, metadata: dict, timeout_s: float = 120.0):
        super().__init__()
        from fabrivla_rl.envs.suite import get_suite

        self.uri, self.metadata, self.timeout_s = uri, metadata, timeout_s
        self.tasks = get_suite(metadata["suite"]).tasks
        self._connection = None

    def _ask(self, request: dict) -> dict:
        try:
            if self._connection is None:
                self._connection, _ = connect(self.uri, self.timeout_s)
            self._connection.send(wire.packb(request))
            answer = self._connection.recv(timeout=self.timeout_s)
        except (OSError, TimeoutError, EOFError) as err:
            self._connection = None
            raise EnvError(
                f"the policy server at {self.uri} went away ({type(err).__name__}: {err}); rerun to resume"
            ) from err
        except Exception as err:  # websockets' ConnectionClosed and friends
            self._connection = None
            raise EnvError(f"the policy server at {self.uri} closed the connection ({err}); rerun to resume") from err
        if isinstance(answer, str):
            raise EnvError(f"the policy server at {self.uri} refused a query: {answer}")
        return wire.unpackb(answer)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        batch = tensordict.batch_size
        flat = tensordict.reshape(-1) if len(batch) != 1 else tensordict
        n = flat.batch_size[0]
        instructions = flat[keys.INSTRUCTION_KEY] if keys.INSTRUCTION_KEY in flat.keys() else None
        instructions = [instructions] * n if isinstance(instructions, str) else instructions
        task_index = flat.get(keys.PLAN_TASK_INDEX_KEY, None)
        seeds = flat.get(keys.NOISE_SEED_KEY, None)
        images = flat.get(keys.IMAGE_KEY)
        request = {
            f"observation/image/{c}": images.get(c).permute(0, 2, 3, 1).contiguous().numpy()
            for c in self.metadata["cameras"]
        }
        request["observation/state"] = flat.get(keys.STATE_KEY).float().numpy()
        if instructions is not None:  # an idle slot may hold no instruction; its answer is never read
            request["prompt"] = [text or "(idle)" for text in instructions]
        if task_index is not None:
            request["task"] = [self.tasks[t] if t >= 0 else None for t in task_index.reshape(-1).tolist()]
        if seeds is not None:
            request["noise_seed"] = seeds.reshape(-1).to(torch.int64).numpy()
        # the whole batch in one frame: the server makes one policy call of it, as a local policy would
        answers = self._ask({"batch_size": n, **request})["batch"]
        template = answers[0]
        picks = {
            keys.ACTION_KEY: lambda a: a["actions"],
            keys.POLICY_CONTEXT_KEY: lambda a: a["policy_query"]["context"],
            keys.POLICY_STATE_KEY: lambda a: a["policy_query"]["state"],
        }
        if "jcac" in template:  # the server's own JCAC (a client-side --jcac overwrites these)
            picks[(keys.JCAC_KEY, "sigma")] = lambda a: a["jcac"]["sigma"]
            picks[(keys.JCAC_KEY, "radius")] = lambda a: a["jcac"]["radius"]
        for key, pick in picks.items():
            value = _stack(answers, pick, template)
            tensordict.set(key, value.reshape(*batch, *value.shape[1:]))
        return tensordict


def _stack(answers, pick, template) -> torch.Tensor:
    return torch.stack([torch.from_numpy(np.array(pick(a))) for a in answers])


def connect(uri: str, timeout_s: float = 30.0):
    """A connection to ``uri`` and the server's metadata (a one-line error when nobody answers)."""
    try:
        from websockets.sync.client import connect as ws_connect
    except ImportError as err:
        raise ConfigurationError("a ws:// policy needs the serve extra: pip install -e '.[serve]'") from err
    try:
        connection = ws_connect(uri, compression=None, max_size=None, open_timeout=timeout_s)
        return connection, wire.unpackb(connection.recv(timeout=timeout_s))
    except (OSError, TimeoutError) as err:
        raise EnvError(f"no policy server answers at {uri} ({err}); start one with `fabrivla-rl serve`") from err


def served_label(spec: str, policy: str) -> str:
    """A remote policy's label: the server's own label in brackets, its " + JCAC " renamed.

    The client may attach its own JCAC set (appended as " + JCAC ..."), so the server's must
    not read as one; :func:`~fabrivla_rl.policies.loading.policy_from_label` knows a served
    policy is not re-loadable from its label.

    Examples:
        >>> served_label("ws://127.0.0.1:8000", "FabriVLA ckpt + JCAC cal.json")
        'served by ws://127.0.0.1:8000 (FabriVLA ckpt with JCAC cal.json)'
    """
    return f"served by {spec} ({policy.replace(' + JCAC ', ' with JCAC ')})"


def remote_policy(spec: str, *, suite=None, n_exec=None, noise_std=None, cameras=None):
    """The :class:`~fabrivla_rl.policies.loading.LoadedPolicy` of the server at ``spec`` (``ws://HOST:PORT``)."""
    from fabrivla_rl.policies.loading import LoadedPolicy

    connection, meta = connect(spec)
    connection.close()
    for name, value, served in (("--suite", suite, meta["suite"]), ("--n-exec", n_exec, meta["n_exec"])):
        if value is not None and value != served:
            raise ConfigurationError(f"{name} {value} does not match the served policy's ({served})")
    if noise_std is not None:
        raise ConfigurationError("--noise-std does not apply to a served policy (its noise seed travels per query)")
    if cameras is not None and tuple(cameras) != tuple(meta["cameras"]):
        raise ConfigurationError(f"the served policy reads cameras {', '.join(meta['cameras'])}")
    return LoadedPolicy(
        RemotePolicy(spec, meta),
        served_label(spec, meta["policy"]),
        meta["suite"],
        int(meta["n_exec"]),
        tuple(meta["cameras"]),
        0.05,
        meta["policy_fingerprint"],
    )
