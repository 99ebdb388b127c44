"""Running evaluation episodes: one episode (`run_episode`), a whole plan with resume and workers (`run_evaluation`).

An evaluation is a plan: a suite, its first `maps` maps, agent counts, algorithm labels (see
`hybrid.eval.agents`), a base seed and the env settings. Episode (map m, k agents, algorithm a) plays
`suite.instance(m, k)` (`suite[m].first(k)` for the paper's suites and any plain sequence; the
benchmark's own k-agent instance for the pogema-* suites, `envs.suites.suite_instance`) with env and
agent both seeded by `episode_seed(base, m, k)`, so every
algorithm meets the same collision draws' seed on the same (m, k), and the same plan gives the
same results whatever the number of workers.

Results go to `DIR/episodes.jsonl`, one JSON object per line, appended and flushed as each episode
ends; a rerun with the same `DIR` skips the episodes already there (a truncated last line left by
a crash is dropped), so an interrupted run loses at most the episodes in flight.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import gzip
import json
import multiprocessing
import os
import signal
import sys
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from envs.settings import EnvSettings
from envs.suites import suite_instance
from envs.suites.suite import POGEMA_PLACEMENT, Suite, instance_name
from hybrid.eval.agents import parse_spec
from hybrid.eval.lifelong import score
from hybrid.eval.records import check_record, record_key, repeated_records
from hybrid.eval.tasks import (
    RECORD_FORMAT,
    Episode,
    EpisodeFailed,
    EvaluationError,
    RunStopped,
    Task,
    first_compiles,
    package_version,
    run_task,
    settings_record,
    warm_up_task,
)

# Re-exported: one episode, and the names callers have always taken from here (hybrid.eval.tasks has them).
from hybrid.eval.tasks import EpisodeOutcome as EpisodeOutcome
from hybrid.eval.tasks import episode_record as episode_record
from hybrid.eval.tasks import run_episode as run_episode
from hybrid.eval.tasks import warm_up as warm_up

EPISODES_FILE = "episodes.jsonl"
SEED_MAP_STRIDE = 1_000  # episode_seed = base * SEED_BASE_STRIDE + map * SEED_MAP_STRIDE + agents
SEED_BASE_STRIDE = 1_000_000


class EvaluationInterrupted(KeyboardInterrupt):
    """Ctrl-C during `run_evaluation`: what was finished is on disk; `done` of `total` episodes are saved."""

    def __init__(self, done: int, total: int, path: Path):
        super().__init__(f"interrupted: {done} of {total} episodes saved in {path}")
        self.done, self.total, self.path = done, total, path


# --- suites -------------------------------------------------------------------------------------

SuiteLoader = Callable[[], Sequence[Any]]  # () -> a sequence of envs.Scenario
_EXTRA_SUITES: dict[str, SuiteLoader] = {}


def suite_names() -> tuple[str, ...]:
    """The suites `load_named_suite` knows: `envs.SUITE_NAMES`, then any added with `register_suite`."""
    import envs

    return tuple(envs.SUITE_NAMES) + tuple(n for n in _EXTRA_SUITES if n not in envs.SUITE_NAMES)


def register_suite(name: str, loader: SuiteLoader, *, replace: bool = False) -> None:
    """Make `loader()` (a sequence of Scenarios) available as suite `name` (tests, custom benchmarks); a built-in
    suite's name (`envs.SUITE_NAMES`) is refused unless `replace=True` asks to shadow it."""
    import envs

    if not isinstance(name, str) or not name.strip():
        raise EvaluationError(f"a suite name must be a non-empty string, got {name!r}")
    if not callable(loader):
        raise EvaluationError(f"the loader of suite {name!r} must be callable, got {type(loader).__name__}")
    if name in envs.SUITE_NAMES and not replace:
        raise EvaluationError(f"{name!r} is a built-in suite; pass replace=True to shadow it, or use another name")
    _EXTRA_SUITES[name] = loader


def unregister_suite(name: str) -> None:
    _EXTRA_SUITES.pop(name, None)


def load_named_suite(name: str, folder: str | Path | None = None) -> Sequence[Any]:
    """The scenarios of suite `name`, with an error listing the known suites for an unknown one. A user-file
    suite (`file:...`, from `eval --map-file`) is read from the eval folder `folder` that keeps its files."""
    import envs
    from envs.suites import user_files

    if user_files.is_user_suite(name) and name not in _EXTRA_SUITES:
        if folder is None:
            raise EvaluationError(
                f"suite {name!r} is a user's own map (eval --map-file): replay its episodes with view --from DIR, "
                "or play it with eval --map-file FILE"
            )
        return user_files.load_from_folder(name, folder)
    if name in _EXTRA_SUITES:
        return _load_registered(name)
    if name in envs.SUITE_NAMES:
        return envs.load_suite(name)
    raise EvaluationError(f"unknown suite {name!r}; known suites: {', '.join(suite_names())}")


def _load_registered(name: str) -> Sequence[Any]:
    """A registered loader's scenarios; whatever it raises comes back as one line naming the suite."""
    try:
        scenarios = _EXTRA_SUITES[name]()
    except (EvaluationError, KeyboardInterrupt):
        raise
    except Exception as exc:  # noqa: BLE001 - a plugin's loader may raise anything; the suite is named instead
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise EvaluationError(f"the loader of suite {name!r} failed: {type(exc).__name__}: {first}") from None
    if not isinstance(scenarios, Sequence) or isinstance(scenarios, (str, bytes)) or not len(scenarios):
        raise EvaluationError(f"the loader of suite {name!r} must return a non-empty sequence of scenarios")
    return scenarios


# --- the plan -----------------------------------------------------------------------------------


def episode_seed(base: int, map_index: int, agents: int) -> int:
    """The seed of episode (map, agents): `base * 1_000_000 + map * 1_000 + agents` (maps, agents < 1000)."""
    if not (0 <= map_index < SEED_BASE_STRIDE // SEED_MAP_STRIDE and 0 < agents < SEED_MAP_STRIDE and base >= 0):
        raise EvaluationError(
            f"episode_seed needs base >= 0, 0 <= map < 1000, 0 < agents < 1000; "
            f"got base={base}, map={map_index}, agents={agents}"
        )
    return base * SEED_BASE_STRIDE + map_index * SEED_MAP_STRIDE + agents


@dataclass(frozen=True)
class EvalPlan:
    """What to run: suite `suite`, maps first_map..first_map+maps-1, each agent count, each algorithm label,
    seeded from `seed` (a held-out split is a later `first_map`)."""

    suite: str
    maps: int
    agents: tuple[int, ...]
    algos: tuple[str, ...]
    seed: int = 0
    settings: EnvSettings = field(default_factory=EnvSettings)
    first_map: int = 0

    @property
    def map_indices(self) -> range:
        return range(self.first_map, self.first_map + self.maps)

    def episodes(self) -> list[Episode]:
        """Every episode in the order they are run: by agent count, then map, then algorithm."""
        return [
            Episode(self.suite, m, k, a, episode_seed(self.seed, m, k))
            for k in self.agents
            for m in self.map_indices
            for a in self.algos
        ]

    def check(self, scenarios: Sequence[Any]) -> None:
        """Raise `EvaluationError` (or `AlgorithmError`) naming the first thing wrong with this plan on `scenarios`."""
        if not self.agents:
            raise EvaluationError("no agent counts given")
        if not self.algos:
            raise EvaluationError("no algorithms given")
        if not 0 <= self.first_map < len(scenarios):
            raise EvaluationError(
                f"the first map must be in 0..{len(scenarios) - 1} (suite {self.suite!r} has {len(scenarios)} maps), "
                f"got {self.first_map}"
            )
        if not 1 <= self.maps <= len(scenarios) - self.first_map:
            raise EvaluationError(
                f"maps must be in 1..{len(scenarios) - self.first_map} (suite {self.suite!r} has {len(scenarios)} maps"
                + (f", from map {self.first_map}" if self.first_map else "")
                + f"), got {self.maps}"
            )
        if self.first_map + self.maps > SEED_BASE_STRIDE // SEED_MAP_STRIDE:
            raise EvaluationError(
                f"at most {SEED_BASE_STRIDE // SEED_MAP_STRIDE} maps (the seed formula), got {self.first_map + self.maps}"
            )
        most = min(scenarios[m].num_agents for m in self.map_indices)
        for k in self.agents:
            if not 1 <= k <= most:
                raise EvaluationError(
                    f"agent count {k} is out of range: suite {self.suite!r} has {most} agents per map"
                )
        if self.seed < 0:
            raise EvaluationError(f"seed must be >= 0, got {self.seed}")
        for label in self.algos:
            parse_spec(label)


# --- the log ------------------------------------------------------------------------------------


def read_episode_lines(path: str | Path) -> list[tuple[int, dict[str, Any]]]:
    """(line number, record) of every record of an episodes.jsonl file (or of its gzip, episodes.jsonl.gz, as
    kept under archive/), each checked for the fields and types a record has; a truncated (unparsable,
    unterminated) last line is skipped. Anything else wrong is an EvaluationError naming the file and line."""
    path = Path(path)
    if not path.exists():
        return []
    try:
        data = gzip.decompress(path.read_bytes()) if path.suffix == ".gz" else path.read_bytes()
    except (OSError, EOFError) as exc:  # a folder, no permission, a broken gzip
        raise EvaluationError(f"{path}: cannot read it ({type(exc).__name__}: {exc})") from None
    lines = data.split(b"\n")
    records = []
    for lineno, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except (ValueError, RecursionError):  # JSONDecodeError, invalid UTF-8, nesting too deep
            if lineno == len(lines):  # the unterminated tail a crash can leave
                continue
            raise EvaluationError(f"{path}:{lineno}: not a JSON line; fix or remove it to resume") from None
        records.append((lineno, check_record(record, f"{path}:{lineno}")))  # hybrid.eval.records
    return records


def read_episodes(path: str | Path) -> list[dict[str, Any]]:
    """The records of an episodes.jsonl file (`read_episode_lines` without the line numbers)."""
    return [record for _, record in read_episode_lines(path)]


def foreign_records(
    lines: Sequence[tuple[int, Mapping[str, Any]]], plan: EvalPlan, scenarios: Sequence[Any]
) -> list[tuple[int, str]]:
    """(line, why) for every record of an episodes.jsonl this run cannot resume from: a second record of one
    episode, another record format or package version, an `algo_name` that is not its spec's, or (for this
    plan's episodes) a scenario name that is not the suite's map's."""
    out = repeated_records(lines)
    repeated = {lineno for lineno, _ in out}
    version = package_version()
    wanted = {ep.key for ep in plan.episodes()}
    for lineno, record in lines:
        key = record_key(record)
        if lineno in repeated:
            continue
        name = _instance_name(scenarios, record["map"], record["agents"]) if key in wanted else None
        if record.get("format") != RECORD_FORMAT:
            out.append((lineno, f"record format {record.get('format')!r}, this version writes {RECORD_FORMAT}"))
        elif record.get("version") != version:
            out.append((lineno, f"written by mapf-hybrid {record.get('version')!r}, this is {version}"))
        elif "algo_name" in record and record["algo_name"] != record["algo"].partition(":")[0].strip():
            out.append((lineno, f"algo_name {record['algo_name']!r} is not that of its algo {record['algo']!r}"))
        elif name is not None and record.get("scenario", "") != name:
            out.append(
                (lineno, f"map {record['map']} is scenario {name!r}, the record's is {record.get('scenario')!r}")
            )
    return sorted(out)


def _instance_name(scenarios: Sequence[Any], map_index: int, agents: int) -> str:
    """The scenario name the record of episode (map, agents) holds: its instance's (`suite_instance`), found without
    placing the agents (a POGEMA-placed instance is named `instance_name(map's scenario, agents)`)."""
    scenario = scenarios[map_index]
    if isinstance(scenarios, Suite) and scenarios.placement == POGEMA_PLACEMENT:
        return instance_name(scenario, agents)
    return getattr(scenario, "name", "")


_NO_SPACE = (errno.ENOSPC, errno.EDQUOT)


def write_failed(path: Path, exc: OSError, kept: str) -> RunStopped:
    """The one-line error of a failed write to `path`: the disk is full (ENOSPC, EDQUOT) or another OSError,
    what is `kept`, and that a rerun of the same command resumes."""
    code = errno.errorcode.get(exc.errno or 0, type(exc).__name__)
    what = "the disk is full" if exc.errno in _NO_SPACE else "cannot write it"
    return RunStopped(
        f"{path}: {what} ({code}: {exc.strerror or exc}); {kept}: free some space and rerun the same command to resume"
    )


class EpisodeLog:
    """An episodes.jsonl opened for appending (exclusively locked), after dropping any truncated last line.

    Unbuffered: each record is written with `os.write` until all its bytes are down, and a write that fails
    part way (a full disk) is cut back to the file's previous length, so every line is whole or absent."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "a+b", buffering=0)
        except OSError as exc:  # a folder where the file should be, no permission, a read-only disk
            raise EvaluationError(f"{self.path}: cannot write it ({type(exc).__name__}: {exc.strerror})") from None
        try:
            fcntl.flock(self._file.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._file.close()
            raise EvaluationError(
                f"{self.path} is being written by another run; wait for it or use another --out"
            ) from None
        self._drop_partial_tail()
        self.lines = read_episode_lines(self.path)  # (line number, record): resume names lines

    def _drop_partial_tail(self) -> None:
        self._file.seek(0)
        data = self._file.read()
        if data and not data.endswith(b"\n"):
            keep = data.rfind(b"\n") + 1
            tail = data[keep:]
            try:
                json.loads(tail)
            except json.JSONDecodeError:
                self._file.truncate(keep)
            else:
                self._whole(b"\n", "the episodes before it are kept")

    def append(self, record: Mapping[str, Any]) -> None:
        """Write one record as one line and flush it to the disk: whole, or (a failed write) absent."""
        self._whole((json.dumps(record, separators=(",", ":")) + "\n").encode(), "the finished episodes are kept")

    def _whole(self, data: bytes, kept: str) -> None:
        """Append `data` and fsync; on an OSError cut the file back to its length before and raise `RunStopped`."""
        fd = self._file.fileno()
        start = os.lseek(fd, 0, os.SEEK_END)
        try:
            view = memoryview(data)
            while view:
                view = view[self._write(fd, view) :]
            os.fsync(fd)
        except OSError as exc:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, start)
            raise write_failed(self.path, exc, kept) from None

    @staticmethod
    def _write(fd: int, data: memoryview) -> int:
        """One `os.write` (a test makes it fail): the number of bytes written, perhaps fewer than given."""
        return os.write(fd, data)

    def close(self) -> None:
        self._file.close()

    def fileno(self) -> int:
        """The descriptor that holds the lock (workers close their inherited copy)."""
        return self._file.fileno()

    def __enter__(self) -> EpisodeLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _check_settings(records: Iterable[Mapping[str, Any]], settings: EnvSettings, path: Path) -> None:
    want = settings_record(settings)
    for record in records:
        have = {k: record.get(k) for k in want}
        if have != want:
            raise EvaluationError(f"{path} holds episodes run with {have}, this run asks for {want}; use another --out")


# --- running a plan -----------------------------------------------------------------------------


_PR_SET_PDEATHSIG = 1  # Linux prctl option: the signal a process gets when its parent dies


def _worker_start(parent: int, log_fd: int) -> None:
    """In each worker: leave Ctrl-C to the parent (which stops them), die on SIGTERM as usual, die with the
    parent (Linux: PR_SET_PDEATHSIG; elsewhere the check below at least catches a parent already gone), and
    drop the inherited descriptor of the locked episodes.jsonl, so the lock dies with the parent."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if sys.platform.startswith("linux"):
        import ctypes

        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent:  # the parent died before the line above took effect
        os._exit(1)
    with contextlib.suppress(OSError):
        os.close(log_fd)


class _Pool:
    """Runs tasks in the parent (workers=1) or in forked worker processes, yielding records as they finish."""

    def __init__(self, tasks: Sequence[Task], workers: int, log_fd: int):
        self._tasks = tasks
        self._executor: ProcessPoolExecutor | None = None
        if workers > 1 and len(tasks) > 1:
            self._executor = ProcessPoolExecutor(
                max_workers=min(workers, len(tasks)),
                mp_context=multiprocessing.get_context("fork"),
                initializer=_worker_start,
                initargs=(os.getpid(), log_fd),
            )
            # A first run's kernels compile in parallel, once, before the episodes (tasks.first_compiles); the fork
            # context starts every worker at the first submit.
            self._warming = [self._executor.submit(warm_up_task, t) for t in first_compiles(tasks)]

    def results(self) -> Iterator[dict[str, Any]]:
        if self._executor is None:
            for task in self._tasks:
                yield run_task(task)
            return
        wait(self._warming)
        self._episodes: dict[Future, Episode] = {self._executor.submit(run_task, t): t.episode for t in self._tasks}
        self._pending: set[Future] = set(self._episodes)
        while self._pending:
            finished, self._pending = wait(self._pending, return_when=FIRST_COMPLETED)
            lost = None  # the episodes a dead worker took with it: every finished one is yielded first
            for future in sorted(finished, key=lambda f: self._episodes[f].key):
                if isinstance(future.exception(), BrokenProcessPool):
                    lost = lost or self._episodes[future]
                    continue
                yield future.result()
            if lost is not None:
                raise EpisodeFailed(
                    f"a worker process died (killed, or out of memory) while episodes were running, among them "
                    f"map={lost.map} agents={lost.agents} algo={lost.algo!r} seed={lost.seed}; the finished "
                    f"episodes are kept: rerun the same command to resume"
                )

    def __enter__(self) -> _Pool:
        return self

    def __exit__(self, exc_type: type | None, *exc: object) -> None:
        if self._executor is None:
            return
        if exc_type is None:
            self._executor.shutdown(wait=True)
            return
        # Interrupted or failed: stop the episodes in flight now instead of waiting for them.
        terminate = getattr(self._executor, "terminate_workers", None)  # Python >= 3.14
        if terminate is not None:
            terminate()
        else:
            for process in list(getattr(self._executor, "_processes", {}).values()):
                process.terminate()
        self._executor.shutdown(wait=True, cancel_futures=True)


BACKENDS = ("local", "ray")


def _make_pool(
    tasks: Sequence[Task], workers: int, log_fd: int, backend: str, address: str | None, ray_mode: str
) -> Any:
    """The local pool, or (`backend="ray"`) a Ray pool; imported only then, so the local path never imports Ray."""
    if backend == "local":
        return _Pool(tasks, workers, log_fd)
    from hybrid.eval.ray_backend import RayPool

    return RayPool(tasks, workers, address, ray_mode)


@dataclass(frozen=True)
class EvalRun:
    """The outcome of `run_evaluation`: the plan's records in plan order and how many were run or found."""

    plan: EvalPlan
    records: tuple[dict[str, Any], ...]
    ran: int
    skipped: int
    path: Path
    foreign: int = 0  # records of the file left out of this run (`skip_foreign`)


def run_evaluation(
    plan: EvalPlan,
    out_dir: str | Path,
    scenarios: Sequence[Any] | None = None,
    workers: int = 1,
    progress: bool | None = None,
    skip_foreign: bool = False,
    backend: str = "local",
    address: str | None = None,
    ray_mode: str = "tasks",
) -> EvalRun:
    """Run every episode of `plan` not already in `out_dir/episodes.jsonl`, appending each record as it ends.

    `scenarios` defaults to `load_named_suite(plan.suite)`. `progress`: a tqdm bar (None: only on a
    terminal). Ctrl-C raises `EvaluationInterrupted` once the finished lines are safely written. Records
    this run cannot resume from (`foreign_records`) are refused with an EvaluationError naming the first,
    or with `skip_foreign` left out of the run (and counted in `EvalRun.foreign`; the file keeps them).
    `backend="ray"` runs the episodes on Ray (`hybrid.eval.ray_backend`: a local Ray of `workers` CPUs, or the
    cluster at `address`; `ray_mode` "tasks" or "actors") with the same records, resume and tables.
    """
    if workers < 1:
        raise EvaluationError(f"workers must be >= 1, got {workers}")
    if backend not in BACKENDS:
        raise EvaluationError(f"unknown backend {backend!r}; known: {', '.join(BACKENDS)}")
    if address is not None and backend != "ray":
        raise EvaluationError("an address is only for backend 'ray'")
    scenarios = load_named_suite(plan.suite) if scenarios is None else scenarios
    plan.check(scenarios)
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise EvaluationError(f"--out {out_dir} exists and is not a folder")
    wanted = plan.episodes()
    with EpisodeLog(out_dir / EPISODES_FILE) as log:
        foreign = foreign_records(log.lines, plan, scenarios)
        if foreign and not skip_foreign:
            lineno, why = foreign[0]
            raise EvaluationError(
                f"{log.path}:{lineno}: {why}; {len(foreign)} record(s) do not belong to this run: use another "
                f"--out, or --skip-foreign to leave them out"
            )
        left_out = {lineno for lineno, _ in foreign}
        kept = [record for lineno, record in log.lines if lineno not in left_out]
        _check_settings(kept, plan.settings, log.path)
        done: dict[tuple, dict[str, Any]] = {}
        for record in kept:
            done.setdefault(record_key(record), record)
        todo = [ep for ep in wanted if ep.key not in done]
        skipped = len(wanted) - len(todo)
        tasks = [Task(ep, suite_instance(scenarios, ep.map, ep.agents), plan.settings) for ep in todo]
        scores = [score(done[ep.key]) for ep in wanted if ep.key in done]  # ISR, or a lifelong throughput
        ran = 0
        try:
            with (
                _sigterm_as_interrupt(),
                _make_pool(tasks, workers, log.fileno(), backend, address, ray_mode) as pool,
                _progress_bar(len(wanted), skipped, progress) as bar,
            ):
                if scores:
                    _show_score(bar, scores)
                for record in pool.results():
                    log.append(record)
                    done[record_key(record)] = record
                    ran += 1
                    scores.append(score(record))
                    bar.update(1)
                    _show_score(bar, scores)
        except KeyboardInterrupt:
            raise EvaluationInterrupted(skipped + ran, len(wanted), log.path) from None
    records = tuple(done[ep.key] for ep in wanted)
    return EvalRun(plan=plan, records=records, ran=ran, skipped=skipped, path=log.path, foreign=len(foreign))


def _show_score(bar: Any, scores: Sequence[tuple[str, float]]) -> None:
    """The mean headline number so far (ISR, or a lifelong run's throughput) beside the progress bar."""
    bar.set_postfix({scores[0][0]: f"{np.mean([value for _, value in scores]):.3f}"})


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """Treat SIGTERM like Ctrl-C while episodes run, so workers are stopped and the log is closed cleanly."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def _progress_bar(total: int, initial: int, enabled: bool | None) -> Iterator[Any]:
    from tqdm import tqdm

    if enabled is None:
        enabled = sys.stderr.isatty()
    bar = tqdm(total=total, initial=initial, desc="episodes", unit="ep", disable=not enabled, dynamic_ncols=True)
    try:
        yield bar
    finally:
        bar.close()
