"""The Ray runtime: an actor a file (env_worker, replay_actor, learner_actors, weight_store, with
what they share in actor_common, and the replay's shards in replay_shards), the table of a run's actors (actor_table), their resource
requests (resources) and the driver that starts, watches and stops them (ray_runtime)."""
