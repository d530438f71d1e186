"""Run the dataset's shard function as Ray tasks (the optional `ray` extra).

Same unit of work as the process pool (`generate.make_shard`), so a dataset made on a
cluster is identical to one made on a laptop. Connects to a running cluster when
RAY_ADDRESS is set, otherwise starts a local Ray.
"""

from __future__ import annotations

from collections.abc import Iterator


def run_with_ray(shard_args: list[tuple], num_cpus_per_task: float = 1.0) -> Iterator[dict]:
    """Submit one task per shard; yields each shard's state counts as it finishes."""
    try:
        import ray
    except ImportError as err:
        raise SystemExit("--engine ray needs Ray: pip install 'cdm_ros[ray]'") from err
    from cdm_ros.dataset.generate import make_shard

    started_here = not ray.is_initialized()
    if started_here:
        ray.init(include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        task = ray.remote(num_cpus=num_cpus_per_task)(make_shard)
        pending = [task.remote(*args) for args in shard_args]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        if started_here:
            ray.shutdown()
