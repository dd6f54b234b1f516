"""Run independent tasks on local processes or on Ray, with one progress bar (the one process
pool of the project: evaluation scenes, convex decompositions, dataset shards).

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

from .errors import ZeroGraspError

__all__ = ["BACKENDS", "map_tasks", "resolve_backend", "run_tasks"]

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
    initializer: Callable | None = None,
    initargs: tuple = (),
    unit: str = "it",
    postfix: Callable[[list], dict] | None = None,
) -> Iterator[tuple[int, object]]:
    """Run ``fn(*args)`` for every entry of ``args_list``; yield ``(index, result)`` as they finish.

    Args:
        fn: A picklable (module-level) function.
        args_list: One argument tuple per task.
        workers: Parallel processes (1: inline in this process, in order).
        backend: ``local``, ``ray`` or ``auto``.
        address: Ray cluster address (``ray`` only; default: a local Ray started here).
        desc: Label of the progress bar.
        progress: Show the progress bar.
        initializer: Called with ``initargs`` once in every worker process (and once here
            before inline runs), e.g. to set thread counts.
        unit: Unit name of the progress bar.
        postfix: ``postfix(results_so_far) -> dict`` shown after the bar.
    """
    from tqdm import tqdm

    backend = resolve_backend(backend)
    bar = tqdm(total=len(args_list), desc=desc, unit=unit, disable=not progress, smoothing=0.05)
    done: list = []

    def tick(res) -> None:
        done.append(res)
        bar.update()
        if postfix is not None:
            bar.set_postfix(postfix(done))

    try:
        if backend == "ray":
            for i, res in _run_ray(fn, args_list, workers, address, initializer, initargs):
                tick(res)
                yield i, res
        elif workers <= 1:
            if initializer is not None:
                initializer(*initargs)
            for i, args in enumerate(args_list):
                res = fn(*args)
                tick(res)
                yield i, res
        else:
            with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                     initializer=initializer, initargs=initargs) as pool:
                futures = {pool.submit(fn, *args): i for i, args in enumerate(args_list)}
                for fut in as_completed(futures):
                    res = fut.result()
                    tick(res)
                    yield futures[fut], res
    finally:
        bar.close()


def map_tasks(fn: Callable, args_list: Sequence[tuple], **kwargs) -> list:
    """:func:`run_tasks`, collected: the results in the order of ``args_list``."""
    results: list = [None] * len(args_list)
    for i, res in run_tasks(fn, args_list, **kwargs):
        results[i] = res
    return results


def _with_initializer(fn, initializer, initargs):
    def run(*args):
        initializer(*initargs)
        return fn(*args)

    return run


def _run_ray(fn, args_list, workers, address, initializer=None, initargs=()):
    import ray

    started = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=max(1, workers), log_to_driver=False, include_dashboard=False)
        started = True
    try:
        task = fn if initializer is None else _with_initializer(fn, initializer, initargs)
        remote = ray.remote(num_cpus=1)(task)
        pending = {remote.remote(*args): i for i, args in enumerate(args_list)}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                i = pending.pop(ref)
                yield i, ray.get(ref)
    finally:
        if started:
            ray.shutdown()
