"""Episodes on Ray: the `--backend ray` of `mapf-hybrid eval` (docs/distributed.md).

The local backend (`hybrid.eval.evaluate._Pool`) forks worker processes on this machine; this one hands the
same episode tasks (`hybrid.eval.tasks.Task`, each played by `run_task`) to Ray, on this machine (a local Ray
started with `workers` CPUs) or on a running cluster (`address`). Everything else stays as it is: the parent
builds the tasks, is the only writer of `episodes.jsonl`, feeds the same progress bar and writes the same
tables; a record is the same bytes but for its timing fields, since every episode is seeded on its own.

- **Tasks** (`mode="tasks"`, the default): one Ray task per episode. Ray keeps a worker process per CPU and
  reuses it, so numba's compile (or cache load) and each algorithm's warm-up happen once per worker process,
  not once per episode. A task whose worker dies (killed, out of memory, a node lost) is run again by Ray,
  up to `RETRIES` times; its result arrives once, so nothing is lost or written twice.
- **Actors** (`mode="actors"`): one long-lived actor per CPU, each given the next episode when it returns
  one (`ray.util.ActorPool`); a dead actor is restarted and its episode retried (`max_restarts`,
  `max_task_retries`). benchmarks/eval_throughput.py measures both.
- Ctrl-C (or SIGTERM): the outstanding tasks are cancelled (their workers stopped), the finished records are
  kept, and the Ray this run started is shut down; the caller exits 130 and the same command resumes.

Ray is an optional extra (`pip install -e ".[ray]"`); this module imports it only when a Ray pool is made, and
the local backend never imports this module.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from hybrid.eval.tasks import EpisodeFailed, EvaluationError, RunStopped, Task, run_task

RETRIES = 3  # runs of an episode after its worker died
RAY_MODES = ("tasks", "actors")
INSTALL_HINT = 'pip install -c constraints.txt -e ".[ray]"'


def import_ray() -> Any:
    """The `ray` module, or a one-line `EvaluationError` saying how to install it."""
    try:
        import ray
    except ImportError:
        raise EvaluationError(f"--backend ray needs Ray, an optional extra: {INSTALL_HINT}") from None
    return ray


def start_ray(ray: Any, workers: int, address: str | None) -> bool:
    """Join the cluster at `address`, or start a local Ray with `workers` CPUs; True if this call started it."""
    if ray.is_initialized():
        return False
    options: dict[str, Any] = dict(include_dashboard=False, logging_level="ERROR", log_to_driver=False)
    options["runtime_env"] = {"env_vars": {"PYTHONHASHSEED": os.environ.get("PYTHONHASHSEED", "0")}}
    try:
        if address:
            ray.init(address=address, **options)
        else:
            ray.init(num_cpus=workers, **options)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        where = f"the Ray cluster at {address!r}" if address else "a local Ray"
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        hint = ""
        if address and os.environ.get("RAY_AUTH_MODE") != "token":
            hint = (
                " (a cluster made by `ray start` uses token authentication since Ray 2.59: set RAY_AUTH_MODE=token "
                "here, with the cluster's token in ~/.ray/auth_token or RAY_AUTH_TOKEN; docs/distributed.md)"
            )
        raise EvaluationError(f"cannot start or join {where}: {first}{hint}") from None
    return True


def _result(ray: Any, ref: Any) -> Any:
    """`ray.get(ref)`, a task's own exception re-raised as itself (an `EpisodeFailed` stays one)."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as exc:
        if isinstance(exc.cause, Exception):
            raise exc.cause from None
        raise


def _cancel(ray: Any, refs: Sequence[Any], force: bool) -> None:
    """Cancel the tasks still running (`force`: stop their worker processes). Only on a cluster we joined: on
    our own local Ray, `ray.shutdown()` stops them all, and cancelling tasks as their replies arrive can abort
    Ray's core worker ("Tried to complete task that was not pending", seen once in CI with Ray 2.60)."""
    for ref in refs:
        try:
            ray.cancel(ref, force=force)
        except Exception:  # noqa: BLE001 - a finished or lost task cannot be cancelled; nothing to do
            pass


def _episode_worker_class(ray: Any) -> Any:
    class EpisodeWorker:
        """A long-lived worker process that plays episodes (its compiled kernels stay loaded)."""

        def run(self, task: Task) -> dict[str, Any]:
            return run_task(task)

    return ray.remote(max_restarts=-1, max_task_retries=RETRIES)(EpisodeWorker)


RAY_LOST = ("LocalRayletDiedError", "RaySystemError", "OwnerDiedError")  # Ray itself gone, not one task


def ray_lost(ray: Any) -> tuple[type[BaseException], ...]:
    """The exception classes of `ray.exceptions` that say this process lost Ray (those this version has)."""
    return tuple(getattr(ray.exceptions, name) for name in RAY_LOST if hasattr(ray.exceptions, name))


def lost_ray_error(exc: BaseException, kept: str = "the finished episodes are kept") -> Exception:
    """The one-line error of a lost Ray (`exc`: its raylet died, ...), saying what was `kept`; a rerun resumes."""
    first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return RunStopped(
        f"Ray stopped under this run ({type(exc).__name__}{': ' + first[:200] if first else ''}); {kept}: rerun "
        f"the same command to resume"
    )


class RayPool:
    """Runs tasks on Ray, yielding records as they finish: the interface of the local `_Pool`."""

    def __init__(self, tasks: Sequence[Task], workers: int, address: str | None = None, mode: str = "tasks"):
        if mode not in RAY_MODES:
            raise EvaluationError(f"unknown Ray mode {mode!r}; known: {', '.join(RAY_MODES)}")
        self._ray = ray = import_ray()
        self._tasks = tasks
        self._mode = mode
        self._started = start_ray(ray, workers, address) if tasks else False
        self._refs: dict[Any, Task] = {}
        self._actors: list[Any] = []
        if not tasks:
            return
        if mode == "tasks":
            remote = ray.remote(max_retries=RETRIES, retry_exceptions=False)(run_task)
            self._refs = {remote.remote(task): task for task in tasks}
        else:
            worker = _episode_worker_class(ray)
            count = max(1, min(workers, len(tasks)))
            self._actors = [worker.remote() for _ in range(count)]

    def results(self) -> Iterator[dict[str, Any]]:
        """The records as their episodes finish; Ray itself lost (`ray_lost`) is one line saying the run resumes."""
        try:
            yield from self._actor_results() if self._mode == "actors" else self._task_results()
        except ray_lost(self._ray) as exc:
            raise lost_ray_error(exc) from None

    def _task_results(self) -> Iterator[dict[str, Any]]:
        ray = self._ray
        pending = list(self._refs)
        while pending:
            finished, pending = ray.wait(pending, num_returns=1)
            for ref in finished:
                yield self._get(ref, self._refs[ref])

    def _actor_results(self) -> Iterator[dict[str, Any]]:
        ray = self._ray
        queue = list(self._tasks)[::-1]
        running: dict[Any, tuple[Any, Task]] = {}
        idle = list(self._actors)
        while queue or running:
            while idle and queue:
                actor, task = idle.pop(), queue.pop()
                running[actor.run.remote(task)] = (actor, task)
            finished, _ = ray.wait(list(running), num_returns=1)
            actor, task = running.pop(finished[0])
            idle.append(actor)
            self._refs = {ref: t for ref, (_, t) in running.items()}
            yield self._get(finished[0], task)

    def _get(self, ref: Any, task: Task) -> dict[str, Any]:
        ray = self._ray
        try:
            return _result(ray, ref)
        except (ray.exceptions.WorkerCrashedError, ray.exceptions.RayActorError, ray.exceptions.NodeDiedError):
            ep = task.episode
            raise EpisodeFailed(
                f"the Ray worker of episode map={ep.map} agents={ep.agents} algo={ep.algo!r} seed={ep.seed} died "
                f"{RETRIES + 1} times; the finished episodes are kept: rerun the same command to resume"
            ) from None

    def __enter__(self) -> RayPool:
        return self

    def __exit__(self, exc_type: type | None, *exc: object) -> None:
        ray = self._ray
        try:
            if not self._started:  # a cluster we joined: stop what still runs there, keep what is done
                if exc_type is not None:
                    _cancel(ray, list(self._refs), force=self._mode == "tasks")
                for actor in self._actors:
                    try:
                        ray.kill(actor)
                    except ray_lost(ray):  # Ray already gone: nothing left to stop
                        break
        finally:
            if self._started:  # our own local Ray: shutting it down stops every task and actor at once
                try:
                    ray.shutdown()
                except ray_lost(ray) as lost:  # its raylet already dead: say so in one line, unless failing already
                    if exc_type is None:
                        raise lost_ray_error(lost) from None


def ray_map(
    function: Callable[..., Any],
    calls: Sequence[tuple[Any, ...]],
    workers: int,
    address: str | None = None,
    shared: tuple[Any, ...] = (),
    on_result: Callable[[Any], None] | None = None,
) -> list[Any]:
    """`[function(*shared, *args) for args in calls]`, each call a Ray task (retried if its worker dies), the
    results in the order of `calls`; `shared` arguments are put in Ray's object store once. `on_result` is
    called as each one arrives (a progress bar). Used for the training data (`train.experts.play_all`,
    `train.search_loop`): the rows are the local ones, whatever ran where. Ctrl-C cancels what still runs."""
    ray = import_ray()
    started = start_ray(ray, workers, address) if calls else False
    try:
        remote = ray.remote(max_retries=RETRIES, retry_exceptions=False)(function)
        stored = [ray.put(value) for value in shared]
        refs = [remote.remote(*stored, *args) for args in calls]
        index = {ref: i for i, ref in enumerate(refs)}
        results: list[Any] = [None] * len(refs)
        pending = list(refs)
        try:
            while pending:
                finished, pending = ray.wait(pending, num_returns=1)
                results[index[finished[0]]] = _result(ray, finished[0])
                if on_result is not None:
                    on_result(results[index[finished[0]]])
        except ray_lost(ray) as exc:
            raise lost_ray_error(exc, kept="the results of this batch are not kept") from None
        except BaseException:
            if not started:  # a joined cluster; our own local Ray stops everything when it shuts down
                _cancel(ray, pending, force=True)
            raise
        return results
    finally:
        if started:
            with contextlib.suppress(*ray_lost(ray)):
                ray.shutdown()
