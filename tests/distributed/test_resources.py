"""Learners on GPUs: the device a learner picks from what Ray assigned it, and the up-front check
that the cluster can hold every actor's resource request (distributed/resources.py)."""

import time

import pytest
import ray

from afterstate_rl.distributed.resources import (ResourceError, check_resources, current_learner_device,
                                                 learner_device)
from conftest import own_cluster


# ---------------------------------------------------------------------------------------
# learner_device


def test_no_gpu_ids_means_cpu():
    assert learner_device("model", [], cuda_available=True, cuda_count=4) == "cpu"
    assert learner_device("model", [], cuda_available=False, cuda_count=0) == "cpu"


def test_gpu_ids_with_cuda_mean_the_first_visible_device():
    assert learner_device("policy", [3], cuda_available=True, cuda_count=1) == "cuda:0"
    assert learner_device("policy", ["0", "1"], cuda_available=True, cuda_count=2) == "cuda:0"


@pytest.mark.parametrize("available, count", [(False, 0), (True, 0)])
def test_gpu_ids_without_cuda_raise_a_clear_error(available, count):
    with pytest.raises(ResourceError) as info:
        learner_device("policy", [0], cuda_available=available, cuda_count=count)
    msg = str(info.value)
    assert "policy learner" in msg and "[0]" in msg
    assert "CUDA build of torch" in msg and "policy_learner_gpus=0" in msg


# ---------------------------------------------------------------------------------------
# check_resources against fake node lists


def node(alive=True, **resources):
    return {"NodeID": f"n{id(resources)}", "Alive": alive, "Resources": {"memory": 1e9, **resources}}


def fake(*nodes):
    return lambda: list(nodes)


def test_requests_that_fit_pass_at_once():
    nodes = fake(node(CPU=2), node(CPU=4, GPU=1, accelerator_type_A10G=1))
    start = time.monotonic()
    check_resources({"policy learner": {"CPU": 0.5, "GPU": 0.5}, "model learner": {"CPU": 0.5, "GPU": 0.5},
                     "env worker 0": {"CPU": 0.25, "GPU": 0}, "replay": {"CPU": 0.25}}, nodes=nodes)
    # three thirds of a GPU fit one GPU (epsilon), and zero amounts need no such resource
    check_resources({f"learner {i}": {"GPU": 1 / 3} for i in range(3)} | {"w": {"TPU": 0}}, nodes=nodes)
    assert time.monotonic() - start < 0.1


def test_gpu_request_on_a_cpu_only_cluster_fails_after_the_timeout():
    start = time.monotonic()
    with pytest.raises(ResourceError) as info:
        check_resources({"policy learner": {"CPU": 0.5, "GPU": 1}}, timeout_s=1.0,
                        nodes=fake(node(CPU=2), node(CPU=2), node(alive=False, CPU=4, GPU=8)))
    waited = time.monotonic() - start
    assert 1.0 <= waited < 2.0
    msg = str(info.value)
    assert "policy learner asks for GPU 1" in msg and "policy_learner_gpus" in msg
    assert "largest node has 0" in msg


def test_a_node_that_appears_while_waiting_is_seen():
    calls = []

    def nodes():
        calls.append(1)
        return [node(CPU=2)] + ([node(CPU=4, GPU=1)] if len(calls) >= 3 else [])

    check_resources({"model learner": {"GPU": 1}}, timeout_s=5.0, nodes=nodes)
    assert len(calls) == 3


def test_a_request_too_big_for_any_one_node_fails_though_the_total_suffices():
    nodes = fake(node(CPU=2, GPU=1), node(CPU=2, GPU=1))
    with pytest.raises(ResourceError) as info:
        check_resources({"model learner": {"CPU": 0.5, "GPU": 2}}, timeout_s=0, nodes=nodes)
    msg = str(info.value)
    assert "model learner asks for GPU 2" in msg and "largest node has 1 (cluster total 2)" in msg
    assert "model_learner_gpus" in msg
    # all resources exist, but never together on one node
    with pytest.raises(ResourceError, match="no node has it all.*GPU 0 of 1 .set by policy_learner_gpus"):
        check_resources({"policy learner": {"CPU": 4, "GPU": 1}}, timeout_s=0,
                        nodes=fake(node(CPU=8), node(CPU=2, GPU=1)))


def test_the_sum_of_requests_must_fit_the_cluster():
    nodes = fake(node(CPU=2), node(CPU=2, GPU=1))
    with pytest.raises(ResourceError) as info:
        check_resources({"policy learner": {"GPU": 0.75}, "model learner": {"GPU": 0.5},
                         **{f"env worker {i}": {"CPU": 1} for i in range(3)}}, timeout_s=0, nodes=nodes)
    msg = str(info.value)
    assert "ask for GPU 1.25" in msg and "the cluster has 1" in msg
    assert "policy learner 0.75 (set by policy_learner_gpus)" in msg and "model_learner_gpus" in msg
    assert "CPU" not in msg  # 3 CPUs of 4: fine


def test_a_missing_custom_resource_is_named():
    with pytest.raises(ResourceError) as info:
        check_resources({"env worker 0": {"CPU": 0.25, "mujoco_license": 1}}, timeout_s=0,
                        nodes=fake(node(CPU=2)))
    msg = str(info.value)
    assert "env worker 0 asks for mujoco_license 1" in msg and "set by" not in msg


# ---------------------------------------------------------------------------------------
# a real two-node cluster, one node advertising a GPU that does not exist


@ray.remote
class Probe:
    def where(self):
        return ray.get_runtime_context().get_node_id(), ray.get_gpu_ids()

    def device(self):
        return current_learner_device("policy")


@pytest.mark.slow  # a two-node cluster (ray.cluster_utils), 13-18 s
def test_a_gpu_actor_lands_on_the_gpu_node_and_explains_missing_cuda(tmp_path):
    from ray.cluster_utils import Cluster

    own_cluster()
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    try:
        gpu_node = cluster.add_node(num_cpus=1, num_gpus=1)
        ray.init(address=cluster.address)
        cluster.wait_for_nodes()
        check_resources({"policy learner": {"CPU": 0.5, "GPU": 1}, "env worker 0": {"CPU": 1}}, timeout_s=5)

        probe = Probe.options(num_gpus=1, num_cpus=0.5).remote()
        node_id, gpu_ids = ray.get(probe.where.remote(), timeout=60)
        assert node_id == gpu_node.node_id and gpu_ids
        with pytest.raises(ResourceError) as info:  # no CUDA in this torch
            ray.get(probe.device.remote(), timeout=30)
        msg = str(info.value)
        assert "policy learner was assigned GPU(s)" in msg and "policy_learner_gpus=0" in msg
        assert "CUDA build of torch" in msg
        ray.kill(probe)

        start = time.monotonic()
        with pytest.raises(ResourceError, match="policy learner asks for GPU 2.*largest node has 1"):
            check_resources({"policy learner": {"GPU": 2}}, timeout_s=1.0)
        assert time.monotonic() - start < 5

        # Through the runtime: the learner is placed on the GPU node and refuses to run without CUDA.
        from afterstate_rl.run import RunConfig
        from afterstate_rl.distributed.ray_runtime import RayRuntime

        config = RunConfig.from_flat({"runtime": "ray", "algo": "sac", "total_steps": 400, "warmup_steps": 100, "batch_size": 32,
                                      "hidden_sizes": [16], "num_envs": 2, "eval_episodes": 1, "chunk_size": 32, "progress": False,
                                      "policy_learner_gpus": 1, "policy_learner_cpus": 0.25, "resource_wait_s": 1})
        start = time.monotonic()
        with pytest.raises(ResourceError, match="policy learner could not start: the policy learner was assigned GPU"):
            RayRuntime(config, tmp_path / "gpu").run()
        assert time.monotonic() - start < 60
        with pytest.raises(ResourceError, match="policy learner asks for GPU 2"):
            RayRuntime(config.replace(policy_learner_gpus=2), tmp_path / "two").run()
    finally:
        ray.shutdown()
        cluster.shutdown()


# ---------------------------------------------------------------------------------------
# the actor table: what start, stop, restart detection and the resource checks read


def test_the_actor_table_names_every_actor_its_request_and_its_node():
    from afterstate_rl.distributed.actor_table import actor_name, actor_requests, actor_table, driver_node_actors
    from afterstate_rl.distributed.learner_actors import DataModelActor, LearnerActor
    from afterstate_rl.distributed.resources import WORKER_CPUS
    from afterstate_rl.run import RunConfig

    config = RunConfig.from_flat({"runtime": "ray", "algo": "as-sac", "num_workers": 3, "worker_resource": "env_slot",
                                  "model_learner_gpus": 0.5})
    table = actor_table(config, "/runs/r", "abc")
    assert [e.name for e in table] == ["weight store", "replay", "model learner", "policy learner",
                                       "env worker 0", "env worker 1", "env worker 2"]
    assert [e.kind for e in table] == ["store", "replay", "learner", "learner", "worker", "worker", "worker"]
    assert driver_node_actors(config) == ("weight store", "replay")
    requests = actor_requests(config)
    assert "weight store" not in requests  # it asks for nothing
    assert requests["model learner"] == {"CPU": 0.5, "GPU": 0.5} and requests["env worker 2"] == {"CPU": WORKER_CPUS, "env_slot": 1.0}
    # peers by the names the runtime gives them, never a handle
    policy = table[3]
    assert policy.actor_class is LearnerActor and policy.role == "policy"
    assert policy.args[2:] == ((actor_name("abc", "replay"),), actor_name("abc", "weight store"))
    assert table[1].args[1:] == (("model", "policy"), "/runs/r", 0)  # both learners sample under the limiter

    # A sharded replay: one actor per shard on the driver's node, each worker its shard's name, each learner all of them.
    sharded = RunConfig.from_flat({"runtime": "ray", "algo": "as-sac", "num_workers": 5, "replay_shards": 2})
    entries = {e.name: e for e in actor_table(sharded, "/runs/s", "s")}
    assert [n for n, e in entries.items() if e.kind == "replay"] == ["replay 0", "replay 1"]
    assert [entries[f"replay {k}"].args[3] for k in (0, 1)] == [0, 1]
    assert driver_node_actors(sharded) == ("weight store", "replay 0", "replay 1")
    assert actor_requests(sharded)["replay 1"] == {"CPU": WORKER_CPUS}
    assert [entries[f"env worker {i}"].args[2] for i in range(5)] == [actor_name("s", f"replay {i % 2}") for i in range(5)]
    assert entries["model learner"].args[2] == (actor_name("s", "replay 0"), actor_name("s", "replay 1"))

    assert [e.name for e in actor_table(RunConfig.from_flat({"runtime": "ray", "algo": "sac"})) if e.kind == "learner"] == ["policy learner"]
    mbpo = {e.name: e for e in actor_table(RunConfig.from_flat({"runtime": "ray", "algo": "mbpo"}), "/runs/m", "m")}
    assert mbpo["model learner"].actor_class is DataModelActor
    assert mbpo["replay"].args[1] == ("policy",)  # MBPO's model actor reads the whole replay, outside the limiter
    assert mbpo["policy learner"].args[-1] == actor_name("m", "model learner")  # it samples the model actor's buffer
