"""Run the dataset's shard function as Ray tasks (the optional `ray` extra).

The caller hands over the shard function (the process pool's unit of work,
`generate.make_shard`), so a dataset made on a cluster is identical to one made on a
laptop, and this module needs nothing else from the package. Connects to a running cluster when
RAY_ADDRESS is set, otherwise starts a local Ray.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator


def run_with_ray(make_shard: Callable[..., dict], shard_args: list[tuple],
                 num_cpus_per_task: float = 1.0) -> Iterator[dict]:
    """Submit `make_shard(*args)` as one task per shard; yields each one's result (the
    shard's state counts) as it finishes."""
    try:
        import ray
    except ImportError as err:
        raise SystemExit("--engine ray needs Ray: pip install 'cdm_ros[ray]'") from err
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
