"""What the flow head's output stands for: the velocity (the paper) or the clean chunk.

Its own module because the training loss (:mod:`~fabrivla_rl.policies.fabrivla.model`) and the lean
sampler (:mod:`~fabrivla_rl.policies.fabrivla.sampler`) both convert an output to a velocity.
"""

from __future__ import annotations

import torch

#: What the head outputs: the velocity v (the paper) or the clean chunk â, with v = (â − x_t) / (1 − t).
PREDICTIONS = ("velocity", "clean")
#: In the loss, 1 − t is floored here for the clean parameterisation (its v-space loss weighs the
#: clean-chunk error by 1 / (1 − t)², which t ~ Beta(2, 2) rarely but possibly draws near 1).
CLEAN_LOSS_FLOOR = 0.05


def bounded_clean(out: torch.Tensor, bound: float | None) -> torch.Tensor:
    """The clean chunk â of a head output: ``bound · tanh(out / bound)``, or ``out`` unbounded."""
    return out if bound is None else bound * torch.tanh(out / bound)


def as_velocity(
    out: torch.Tensor, x: torch.Tensor, t: torch.Tensor, prediction: str, floor: float = 0.0, bound: float | None = None
):
    """The velocity the head's output ``out`` stands for at ``(x, t)`` (``t``: ``(B,)``).

    With ``prediction="clean"`` the output is the predicted clean chunk â and v = (â − x) / (1 − t):
    its Jacobian in x is (∂â/∂x − I) / (1 − t), contracting wherever â depends weakly on x, so
    an error of the network cannot grow along the integration as the velocity's own can. The
    sampler's step times are i / N < 1; the loss floors 1 − t at ``floor``. ``bound``: â is
    :func:`bounded_clean` of the output (the last Euler step lands on â, so the sample is bounded too).
    """
    if prediction == "velocity":
        return out
    if prediction != "clean":
        raise ValueError(f"prediction must be one of {PREDICTIONS}, got {prediction!r}")
    remaining = (1 - t).clamp_min(floor) if floor else 1 - t
    return (bounded_clean(out, bound) - x) / remaining.view(-1, *([1] * (x.dim() - 1)))
