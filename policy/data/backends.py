"""Run independent tasks on local processes or on Ray, with one progress bar.

Every task is a pure function of its arguments (it seeds itself), so the results, and the files
tasks write, do not depend on the backend or the number of workers.

* ``local``: a :class:`concurrent.futures.ProcessPoolExecutor` (spawned processes); one worker
  runs the tasks inline.
* ``ray``: Ray tasks on a local Ray started here, or on a cluster given ``address`` (the output
  folder must then be shared by the nodes). Needs the optional ``distributed`` extra.
* ``auto``: Ray if it is installed, else local processes.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed

from zerograsp_env.errors import ZeroGraspError

__all__ = ["BACKENDS", "resolve_backend", "run_tasks"]

BACKENDS = ("auto", "local", "ray")


def resolve_backend(name: str) -> str:
    """Turn ``auto`` into ``ray`` or ``local``; check the name."""
    if name not in BACKENDS:
        raise ZeroGraspError(f"unknown backend {name!r}; valid: {list(BACKENDS)}")
    if name == "auto":
        try:
            import ray  # noqa: F401
        except ImportError:
            return "local"
        return "ray"
    if name == "ray":
        try:
            import ray  # noqa: F401
        except ImportError as exc:
            raise ZeroGraspError("backend 'ray' needs Ray: pip install 'zerograsp-sim[distributed]'") from exc
    return name


def run_tasks(
    fn: Callable,
    args_list: Sequence[tuple],
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    desc: str = "tasks",
    progress: bool = True,
) -> Iterator[tuple[int, object]]:
    """Run ``fn(*args)`` for every entry of ``args_list``; yield ``(index, result)`` as they finish."""
    from tqdm import tqdm

    backend = resolve_backend(backend)
    bar = tqdm(total=len(args_list), desc=desc, disable=not progress, smoothing=0.05)
    try:
        if backend == "ray":
            yield from _run_ray(fn, args_list, workers, address, bar)
        elif workers <= 1:
            for i, args in enumerate(args_list):
                res = fn(*args)
                bar.update()
                yield i, res
        else:
            with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
                futures = {pool.submit(fn, *args): i for i, args in enumerate(args_list)}
                for fut in as_completed(futures):
                    bar.update()
                    yield futures[fut], fut.result()
    finally:
        bar.close()


def _run_ray(fn, args_list, workers, address, bar):
    import ray

    started = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=max(1, workers), log_to_driver=False, include_dashboard=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1)(fn)
        pending = {remote.remote(*args): i for i, args in enumerate(args_list)}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                i = pending.pop(ref)
                bar.update()
                yield i, ray.get(ref)
    finally:
        if started:
            ray.shutdown()
