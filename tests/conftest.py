import pytest

# A few hundred steps of any algorithm: small networks, short episodes, quick evaluation.
TINY = {
    "num_envs": 2,
    "warmup_steps": 100,
    "batch_size": 32,
    "hidden_sizes": [32, 32],
    "model_hidden": 32,
    "eval_episodes": 2,
    "eval_max_episode_steps": 30,
    "eval_interval": 200,
    "log_interval": 100,
    "checkpoint_interval": 200,
    "buffer_size": 5000,
    "progress": False,
}


def applicable(flat: dict) -> dict:
    """`flat` without TINY's model size when the algorithm has no models (RunConfig refuses keys it would ignore)."""
    if str(flat.get("algo", "as-sac")).startswith("as-"):
        return flat
    return {k: v for k, v in flat.items() if k != "model_hidden"}


def as_sets(values: dict) -> list[str]:
    """`values` as the CLI's repeated `--set key=value` arguments (lists written a,b,c)."""
    return [a for k, v in values.items() for a in ("--set", f"{k}={','.join(map(str, v)) if isinstance(v, list) else v}")]


@pytest.fixture
def tiny() -> dict:
    return dict(TINY)


@pytest.fixture(scope="module")
def ray_local():
    """A local Ray instance for one test module: 2 CPUs, no dashboard. Under mutation testing
    (tests/mutation.py sets AFTERSTATE_MUTATION) these tests are skipped: each mutant's tests run
    in a forked process, and Ray's actors would run the code in processes of their own."""
    import os

    import ray

    if os.environ.get("AFTERSTATE_MUTATION"):
        pytest.skip("Ray-backed test: not run under mutation testing")

    ray.init(num_cpus=2, include_dashboard=False)
    yield
    ray.shutdown()
