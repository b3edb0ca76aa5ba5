"""On-policy calibration: q̂ from the frozen policy's own closed-loop states, references by cloning.

Expert-state calibration (the paper's) holds where the scripted expert goes; a policy that
drifts from there leaves the guarantee behind. Here the calibration decisions are the
policy's own, with the expert's prefix from that very state as the reference
(:mod:`fabrivla_rl.envs.cloning`, DAgger-style):

* **one decision per episode**, at D = :func:`~fabrivla_rl.envs.cloning.drawn_decision`
  (layout, task, K) ~ U{0..K-1}, drawn before the episode runs;
* **the population** the guarantee covers: (task, layout, noise, D) drawn as above, and the
  decision at D *given that the episode is still running there* (a success before D
  contributes nothing). Calibration and test episodes are i.i.d. draws of it per task, so
  with the same tasks in both splits the score at a test decision and the n calibration
  scores are exchangeable and P(covered) >= 1 - α (split conformal);
* episodes need to run only up to D (the state there depends only on what came before):
  ``CollectConfig(drawn_window=K, stop_at_drawn=True)``;
* the score is the decision table's ``score`` (max over the executed steps of |A* − Â| / σ,
  σ from the JCAC head the run was collected with), the same rule at calibration and test.

Examples:
    >>> table = RunBuffer("runs/onpolicy/calibration").decisions()  # doctest: +SKIP
    >>> rows = drawn_rows(table, window=20)  # doctest: +SKIP
    >>> artifact = calibrate_on_policy(rows, 0.1, tasks=suite.tasks, condition="nominal", window=20,
    ...                                head="heads/transformer", policy_fingerprint=fp)  # doctest: +SKIP
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from fabrivla_rl.envs.cloning import drawn_decision
from fabrivla_rl.errors import CalibrationError
from fabrivla_rl.policies.jcac.conformal import ON_POLICY, Calibration, calibrate
from fabrivla_rl.policies.jcac.decisions import episode_ids


def decision_law(window: int) -> str:
    """The drawn decision's law, in words (recorded in the artifact)."""
    return f"one decision per episode at D ~ U{{0..{window - 1}}}, given the episode is running at D"


def drawn_mask(table: TensorDict, window: int) -> torch.Tensor:
    """Rows of ``table`` at their episode's drawn decision that have a score (a reference and σ)."""
    drawn = torch.tensor(
        [
            drawn_decision(s, t, window)
            for s, t in zip(table["seed"].tolist(), table["task_index"].tolist(), strict=True)
        ],
        dtype=torch.int64,
    )
    return (table["decision"] == drawn) & torch.isfinite(table["score"])


def drawn_rows(table: TensorDict, window: int) -> TensorDict:
    """The rows at their episode's drawn decision (one per episode that was running there)."""
    return table[drawn_mask(table, window)]


def calibrate_on_policy(
    rows: TensorDict,
    alpha,
    *,
    tasks: list[str] | tuple[str, ...],
    condition: str,
    window: int,
    head: str,
    policy_fingerprint: str | None,
    test_rows: TensorDict | None = None,
    fit_ids=(),
) -> Calibration:
    """A JCAC artifact calibrated on on-policy decisions ``rows`` (from :func:`drawn_rows`).

    ``tasks``: the task table ``task_index`` indexes; ``test_rows``: held-out rows whose
    episodes must not be among the calibration's (refused otherwise).
    """
    if not len(rows):
        raise CalibrationError("no on-policy calibration decisions: no episode was running at its drawn decision")
    ids = [f"{i}@{condition}" for i in episode_ids(rows, list(tasks))]
    test_ids = () if test_rows is None else [f"{i}@{condition}" for i in episode_ids(test_rows, list(tasks))]
    return calibrate(
        rows["score"].double(),
        alpha,
        calibration_ids=ids,
        fit_ids=fit_ids,
        test_ids=test_ids,
        head=head,
        policy_fingerprint=policy_fingerprint,
        distribution=ON_POLICY,
        condition=condition,
        decision_law=decision_law(window),
        tasks=[tasks[i] for i in rows["task_index"].tolist()],
        max_sigma=rows["sigma"].flatten(1).amax(1),
    )


def rescored(table: TensorDict, head) -> TensorDict:
    """``table`` with ``sigma``, ``radius`` (q̂-free: σ), ``max_radius`` and ``score`` from another scale head.

    The rows' prefix and query summaries (``context``, ``state``) feed ``head``; scores are taken
    over the executed steps with a reference, as the collector scores them.
    """
    from fabrivla_rl.policies.jcac.conformal import executed_scores

    out = table.clone()
    with torch.no_grad():
        sigma = head(table["prefix"].float(), table["context"].float(), table["state"].float())
    out["sigma"] = sigma
    out["score"] = executed_scores(table["reference"], table["prefix"].float(), sigma, table["executed_steps"])
    return out


def fit_on_policy_head(table: TensorDict, cfg, fit: dict, head_dir, *, dev_share: float = 0.2, seed: int = 0):
    """Fit a scale head of ``cfg`` on on-policy decisions with a whole reference prefix; save it in ``head_dir``.

    Episodes (``item``) go to the fit or the early-stopping dev part (``dev_share``, seeded), never both.
    Returns ``(head, history, n_fit, n_dev)``.
    """
    from fabrivla_rl.policies.jcac.fit import Decisions, fit_scale_head, save_head

    whole = torch.isfinite(table["reference"]).flatten(1).all(1)
    table = table[whole]
    items = table["item"].unique()
    if len(items) < 2:
        raise CalibrationError("refitting a scale head needs decisions from at least two episodes")
    order = torch.randperm(len(items), generator=torch.Generator().manual_seed(seed))
    dev_items = items[order[: max(1, round(dev_share * len(items)))]]
    is_dev = torch.isin(table["item"], dev_items)

    def part(rows):
        return Decisions(
            rows["prefix"].float(), rows["reference"].float(), rows["context"].float(), rows["state"].float()
        )

    head, history = fit_scale_head(cfg, part(table[~is_dev]), part(table[is_dev]), progress=False, **fit)
    save_head(head, cfg, head_dir)
    return head, history, int((~is_dev).sum()), int(is_dev.sum())


__all__ = ["calibrate_on_policy", "decision_law", "drawn_mask", "drawn_rows", "fit_on_policy_head", "rescored"]
