"""Every TensorDict key of the project, in one place.

The canonical VLA keys come from :mod:`torchrl.data.vla`; the others are ours.
Policies read only :data:`IMAGE_KEY`, :data:`STATE_KEY` and :data:`INSTRUCTION_KEY`.
"""

from torchrl.data.vla import (
    ACTION_CHUNK_KEY,
    ACTION_IS_PAD_KEY,
    ACTION_KEY,
    IMAGE_KEY,
    INSTRUCTION_KEY,
    OBSERVATION_KEY,
    STATE_KEY,
)

__all__ = [
    "ACTION_CHUNK_KEY",
    "ACTION_IS_PAD_KEY",
    "ACTION_KEY",
    "IMAGE_KEY",
    "INSTRUCTION_KEY",
    "OBSERVATION_KEY",
    "STATE_KEY",
    "TRUE_STATE_KEY",
    "PRIVILEGED_KEY",
    "PRIVILEGED_OBS_KEY",
    "EXECUTED_ACTION_KEY",
    "RENDER_REQUEST_KEY",
    "REPLAY_LAST_STEP_KEY",
    "EPISODE_SEED_KEY",
    "STEP_COUNT_KEY",
    "SUCCESS_KEY",
    "EXECUTOR_KEY",
    "EXECUTED_STEPS_KEY",
    "PREFIX_SUCCESS_KEY",
    "POLICY_QUERY_KEY",
    "POLICY_CONTEXT_KEY",
    "POLICY_STATE_KEY",
    "NOISE_SEED_KEY",
    "PLAN_KEY",
    "PLAN_ITEM_KEY",
    "PLAN_TASK_INDEX_KEY",
    "PLAN_DECISION_KEY",
    "PLAN_ERROR_KEY",
    "JCAC_KEY",
    "LATENCY_KEY",
    "REFERENCE_KEY",
    "PREFIX_LENGTH_KEY",
    "CONSTRAINT_ONSETS_KEY",
]

#: The simulator's proprioceptive state beside ``STATE_KEY`` (they differ under state noise).
TRUE_STATE_KEY = (OBSERVATION_KEY, "true_state")
#: Root of simulator-only information. Scripted experts read it; policies never do.
PRIVILEGED_KEY = "privileged"
#: The suite's full simulator observation (on MT50: hand, gripper, objects, previous frame, goal).
PRIVILEGED_OBS_KEY = (PRIVILEGED_KEY, "observation")
#: The action the simulator actually applied at a control step (clipped to the action box).
EXECUTED_ACTION_KEY = "executed_action"
#: Input flag of a base-env step: render the cameras at this step (absent means yes).
RENDER_REQUEST_KEY = "render_request"
#: Input flag of a base-env step: do not step, return the last transition again. The chunk
#: executor sets it when the episode ended inside a prefix that it ran itself.
REPLAY_LAST_STEP_KEY = "replay_last_step"
#: The seed that fixed this episode's layout; a pure function of (task, seed).
EPISODE_SEED_KEY = "episode_seed"
#: Control steps executed since the last reset.
STEP_COUNT_KEY = "step_count"
#: The simulator's success flag at this step.
SUCCESS_KEY = "success"
#: Root of what the chunk executor reports about one decision.
EXECUTOR_KEY = "executor"
#: Control steps executed by this decision (fewer than H_e only when the episode ended).
EXECUTED_STEPS_KEY = (EXECUTOR_KEY, "executed_steps")
#: Whether the success flag was raised at any control step of this decision.
PREFIX_SUCCESS_KEY = (EXECUTOR_KEY, "success")

#: Root of what one policy query exposes besides its actions (read by JCAC and diagnostics).
POLICY_QUERY_KEY = "policy_query"
#: Mean-pooled fused backbone context of the query, ``(e,)``.
POLICY_CONTEXT_KEY = (POLICY_QUERY_KEY, "context")
#: The normalised, zero-padded state the head saw, ``(D,)``.
POLICY_STATE_KEY = (POLICY_QUERY_KEY, "state")
#: Input: seed of the sampling noise of this query (set per episode and decision by collectors).
NOISE_SEED_KEY = (POLICY_QUERY_KEY, "noise_seed")
#: Output: wall time of the policy (+JCAC) call that produced this row (set by collectors).
LATENCY_KEY = (POLICY_QUERY_KEY, "latency_s")

#: Root of what a plan env says about the episode it runs.
PLAN_KEY = "plan"
#: The plan item (episode id) of this row; -1 while the env idles (see collectors/idle.py).
PLAN_ITEM_KEY = (PLAN_KEY, "item")
#: Index of the row's task in its suite's task table.
PLAN_TASK_INDEX_KEY = (PLAN_KEY, "task_index")
#: Index of this decision within its episode.
PLAN_DECISION_KEY = (PLAN_KEY, "decision")
#: Empty, or the error text that ended the episode. A root key: TorchRL's shared-memory
#: workers can write text only at the root of a TensorDict.
PLAN_ERROR_KEY = "plan_error"

#: The expert's reference prefix A* at this decision's state, found by simulator cloning
#: (``(H_e, d)``; NaN where none was computed or the expert's look-ahead ended the episode).
REFERENCE_KEY = ("reference", "prefix")
#: Input of a variable-length chunk executor: how many of the prefix's H_e actions to run
#: this decision (radius-triggered replanning, :mod:`fabrivla_rl.policies.replanning`).
PREFIX_LENGTH_KEY = "prefix_length"

#: Suites with a constraint monitor (LIBERO-Safety-style tasks): the control step at which
#: each (hazard, kind) event first happened this episode, ``-1`` where none did
#: (``int64``, ``(2 * max_hazards,)``: contact, displaced for hazard 0, then hazard 1, ...).
CONSTRAINT_ONSETS_KEY = ("constraint", "onsets")

#: Root of JCAC's outputs: ``sigma``, ``radius`` (= q̂σ), ``max_radius``, ``mean_radius``.
JCAC_KEY = "jcac"
