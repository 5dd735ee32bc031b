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
    """A local Ray instance: 2 CPUs, no dashboard. The first module that asks starts it and the
    next ones share it (each start costs the suite about 5 s); it stops with the session, or
    where a test connects to a cluster of its own (`own_cluster`). Every test stops the actors
    it starts. Under mutation testing (tests/mutation.py sets AFTERSTATE_MUTATION) these tests
    are skipped: each mutant's tests run in a forked process, and Ray's actors would run the code
    in processes of their own."""
    import os

    import ray

    if os.environ.get("AFTERSTATE_MUTATION"):
        pytest.skip("Ray-backed test: not run under mutation testing")
    if not ray.is_initialized():
        ray.init(num_cpus=2, include_dashboard=False)
    yield


def own_cluster() -> None:
    """Disconnect from the shared local Ray instance, before connecting to another cluster."""
    import ray

    if ray.is_initialized():
        ray.shutdown()


@pytest.fixture(scope="session", autouse=True)
def _ray_stops_with_the_session():
    yield
    import sys

    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        ray.shutdown()
