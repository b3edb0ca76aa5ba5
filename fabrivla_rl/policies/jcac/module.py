"""JCAC as a TensorDict module, appended after any chunking policy.

Reads the executed prefix (``action``, ``(H_e, d)``) and the query summaries the policy
wrote (``("policy_query", "context" | "state")``); writes under ``jcac``: ``sigma`` and
``radius`` (= q̂ σ, elementwise, env action units), ``max_radius`` and ``mean_radius``
per decision. ``TensorDictSequential(policy, JCACModule(...))`` is one call per decision.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from fabrivla_rl import keys
from fabrivla_rl.errors import CalibrationError
from fabrivla_rl.policies.jcac.conformal import Calibration, in_joint_box

JCAC_KEY = keys.JCAC_KEY


class JCACModule(TensorDictModuleBase):
    """σ and the calibrated radius q̂σ of one policy query, appended after the policy.

    Examples:
        >>> calibration = Calibration.load("runs/cal/calibration_transformer.json")
        >>> head, _ = load_head("runs/cal/heads/transformer")
        >>> policy = TensorDictSequential(fabrivla_policy, JCACModule(head, calibration))
        >>> td = policy(observation)
        >>> td["jcac", "radius"].shape, td["jcac", "max_radius"]      # (H_e, d), a scalar
        >>> inside, score = policy[-1].contains(td, reference_prefix)
    """

    in_keys = [keys.ACTION_KEY, keys.POLICY_CONTEXT_KEY, keys.POLICY_STATE_KEY]
    out_keys = [(JCAC_KEY, k) for k in ("sigma", "radius", "max_radius", "mean_radius")]

    def __init__(self, head: torch.nn.Module, calibration: Calibration):
        super().__init__()
        self.head = head.eval()
        self.calibration = calibration

    @property
    def device(self) -> torch.device:
        """Where the scale head runs (its parameters' device; the CPU for a parameter-free head)."""
        return next(iter(self.head.parameters()), torch.empty(0, device="cpu")).device

    def sigma(self, td: TensorDictBase) -> torch.Tensor:
        """σ for the tensordict's query, computed on the head's device and returned on the tensordict's."""
        prefix = td.get(keys.ACTION_KEY)
        batched = prefix.ndim == 3
        args = [td.get(k).to(self.device) for k in self.in_keys]
        if not batched:
            args = [a.unsqueeze(0) for a in args]
        if not all(torch.isfinite(a).all() for a in args):
            raise CalibrationError("JCAC inputs contain NaN or infinite values")
        with torch.no_grad():
            sigma = self.head(*[a.float() for a in args]).to(prefix.device)
        return sigma if batched else sigma.squeeze(0)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        sigma = self.sigma(tensordict)
        radius = self.calibration.radius(sigma)
        tensordict.set((JCAC_KEY, "sigma"), sigma)
        tensordict.set((JCAC_KEY, "radius"), radius)
        tensordict.set((JCAC_KEY, "max_radius"), radius.flatten(-2).max(-1).values)
        tensordict.set((JCAC_KEY, "mean_radius"), radius.flatten(-2).mean(-1))
        return tensordict

    def contains(self, tensordict: TensorDictBase, reference: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Whether ``reference`` lies inside the joint box of this query, and its score."""
        prefix = tensordict.get(keys.ACTION_KEY)
        sigma = tensordict.get((JCAC_KEY, "sigma"), None)  # written by forward for this query
        if sigma is None:
            sigma = self.sigma(tensordict)
        if prefix.ndim == 2:
            prefix, sigma, reference = prefix[None], sigma[None], reference[None]
        return in_joint_box(reference.float(), prefix.float(), sigma, self.calibration.q_hat)
