"""The Ray runtime: env-worker, replay, weight-store and learner actors (ray_actors), their
resource requests (resources) and the driver that starts, watches and stops them (ray_runtime)."""
