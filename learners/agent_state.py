"""The checkpoint layout of an agent: one flat dict merged from its policy learner's state and
(if it has one) its model learner's, and split back, so each learner of the Ray runtime saves
and restores its own part of the same file the local runtime writes."""

from __future__ import annotations

WORLD_MODEL_PARTS = ("model", "model_opt")  # ModelLearner.state_dict's
MBPO_MODEL_PARTS = ("ensemble", "ensemble_opt", "ensemble_counters", "model_buffer", "mbpo")  # MBPOModelLearner.state_dict's
MODEL_PARTS = WORLD_MODEL_PARTS + MBPO_MODEL_PARTS


def merge_states(policy_state: dict, model_state: dict | None) -> dict:
    """One agent state from a policy learner's and (if any) a model learner's state."""
    state = {k: v for k, v in policy_state.items() if k != "counters"}
    model_updates = 0
    if model_state is not None:
        state.update({k: v for k, v in model_state.items() if k != "counters"})
        model_updates = model_state["counters"]["model_updates"]
    state["counters"] = {"policy_updates": policy_state["counters"]["policy_updates"], "model_updates": model_updates}
    return state


def split_state(state: dict) -> tuple[dict, dict | None]:
    """The inverse of merge_states: (policy learner state, model learner state or None)."""
    counters = state["counters"]
    policy = {k: v for k, v in state.items() if k not in MODEL_PARTS and k != "counters"}
    policy["counters"] = {"policy_updates": counters["policy_updates"]}
    model = {k: v for k, v in state.items() if k in MODEL_PARTS}
    if not model:
        return policy, None
    return policy, {**model, "counters": {"model_updates": counters["model_updates"]}}
