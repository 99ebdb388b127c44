"""`Suite`: an immutable sequence of scenarios with the seeds they were made from, their rules and agent counts."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import stat
import subprocess
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, overload

from envs.errors import EnvsError, ScenarioError
from envs.generators.pogema import pogema_scenario
from envs.grid import MAX_FILE_BYTES, decode_text, file_path, one_line, read_bytes, read_text, too_large
from envs.scenario import Scenario
from envs.settings import PAPER_SETTINGS, EnvSettings

FIRST_AGENTS = "first"  # instance(m, k) = suite[m].first(k): the paper's 4-, 8- and 16-agent variants
POGEMA_PLACEMENT = "pogema"  # instance(m, k) = POGEMA's own placement of k agents on map m with seeds[m]
PLACEMENTS = (FIRST_AGENTS, POGEMA_PLACEMENT)


class SuiteError(EnvsError, ValueError):
    """An unknown suite name, or a suite file that is malformed or does not match its suite."""


@dataclass(frozen=True)
class Suite(Sequence[Scenario]):
    """An immutable sequence of scenarios (one per map) with the seeds they were made from and the file's metadata.

    - `settings`: the rules the suite is played under by default (the paper's for the paper's suites,
      POGEMA's classic MAPF for the benchmark's); `mapf-hybrid eval` uses them unless told otherwise.
    - `agent_counts`: the agent counts the suite is evaluated at (`eval`'s default `--agents`).
    - `placement`: how `instance(m, k)` makes the k-agent instance of map m: `"first"` keeps the first
      k agents of `suite[m]`; `"pogema"` places k agents with POGEMA's placement and the map's seed,
      as the benchmark does for each agent count (`suite[m]` is then the instance of the largest count).
    - `map_names`: each map's name in its source (the benchmark's map names), or empty.
    """

    name: str
    scenarios: tuple[Scenario, ...]
    seeds: tuple[int, ...]
    info: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)
    settings: EnvSettings = PAPER_SETTINGS
    agent_counts: tuple[int, ...] = ()
    placement: str = FIRST_AGENTS
    map_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.placement not in PLACEMENTS:
            raise SuiteError(f"placement must be one of {PLACEMENTS}, got {self.placement!r}")
        if len(self.seeds) != len(self.scenarios) or (self.map_names and len(self.map_names) != len(self.scenarios)):
            raise SuiteError(
                f"suite {self.name!r}: {len(self.scenarios)} scenarios, {len(self.seeds)} seeds and "
                f"{len(self.map_names)} map names do not match"
            )

    @overload
    def __getitem__(self, index: int) -> Scenario: ...

    @overload
    def __getitem__(self, index: slice) -> Suite: ...

    def __getitem__(self, index: int | slice) -> Scenario | Suite:
        if isinstance(index, slice):
            return dataclasses.replace(
                self,
                scenarios=self.scenarios[index],
                seeds=self.seeds[index],
                map_names=self.map_names[index] if self.map_names else (),
            )
        return self.scenarios[index]

    def __len__(self) -> int:
        return len(self.scenarios)

    def __iter__(self) -> Iterator[Scenario]:
        return iter(self.scenarios)

    def instance(self, index: int, num_agents: int) -> Scenario:
        """The `num_agents`-agent instance of map `index` (see `placement`); what evaluation plays."""
        scenario = self.scenarios[index]
        if not 1 <= num_agents <= scenario.num_agents:
            raise ScenarioError(
                f"suite {self.name!r} map {index}: num_agents must be in 1..{scenario.num_agents}, got {num_agents}"
            )
        if self.placement == FIRST_AGENTS:
            return scenario.first(num_agents)
        return pogema_scenario(
            grid=scenario.grid, num_agents=num_agents, seed=self.seeds[index], name=instance_name(scenario, num_agents)
        )


def instance_name(scenario: Scenario, num_agents: int) -> str:
    """The name of a benchmark instance: its map's scenario name and the agent count."""
    return f"{scenario.name}, {num_agents} agents"


def suite_instance(scenarios: Sequence[Scenario], index: int, num_agents: int) -> Scenario:
    """`scenarios.instance(index, num_agents)` for a `Suite`, `scenarios[index].first(num_agents)` for any other sequence."""
    if isinstance(scenarios, Suite):
        return scenarios.instance(index, num_agents)
    return scenarios[index].first(num_agents)


def suite_settings(scenarios: Sequence[Scenario]) -> EnvSettings:
    """The rules a suite is played under by default: a `Suite`'s `settings`, the paper's for any other sequence."""
    return scenarios.settings if isinstance(scenarios, Suite) else PAPER_SETTINGS


def suite_agent_counts(scenarios: Sequence[Scenario], fallback: Sequence[int] = (4, 8, 16)) -> tuple[int, ...]:
    """A suite's agent counts (`Suite.agent_counts`), else `fallback` (the paper's 4, 8, 16)."""
    counts = scenarios.agent_counts if isinstance(scenarios, Suite) else ()
    return tuple(counts) or tuple(fallback)


class RepositoryFiles:
    """Files of a benchmark's repository at `commit`: a checkout folder (one holding the folder `marker`), or a git
    directory read with git's plumbing. What the import commands read the shipped suite files from.

    Only what the repository holds is read, and only regular files of at most `MAX_FILE_BYTES` bytes of UTF-8 text:
    in a checkout, a symbolic link is followed only while it stays inside the checkout (a link to another file of
    the repository is fine, one to a system file is refused), and a folder, FIFO or device is refused unopened; in a
    git directory, only a blob of a regular file is read (a symbolic link, folder or submodule entry is refused, git
    never follows a link), its size checked with `git ls-tree -l` first. Anything else is a one-line `SuiteError`.
    """

    def __init__(self, repo: str | os.PathLike[str], commit: str, marker: str):
        self.repo = file_path(repo, SuiteError)
        self.commit = commit
        checkout = (self.repo / marker).is_dir()
        self._root = Path(os.path.realpath(self.repo)) if checkout else None
        if not checkout and not self._git_holds_commit():
            raise SuiteError(
                f"{one_line(str(self.repo))}: neither a checkout (no folder {marker}/) nor a git directory holding "
                f"commit {commit[:7]}; give a checkout of the repository or its .git folder"
            )

    def read(self, path: str) -> str:
        """The UTF-8 text of the repository's file `path` (relative to its root), or a one-line `SuiteError`."""
        data = self._checkout_bytes(path) if self._root is not None else self._blob_bytes(path)
        return decode_text(data, self._where(path), SuiteError)

    def _where(self, path: str) -> str:
        return f"{path} in {self.repo}" if self._root is not None else f"{path} at {self.commit[:7]} in {self.repo}"

    def _checkout_bytes(self, path: str) -> bytes:
        assert self._root is not None
        target = Path(os.path.realpath(self._root / path))
        if not target.is_relative_to(self._root):
            raise SuiteError(
                f"{one_line(self._where(path))}: leads to {one_line(str(target))}, outside the repository; "
                "only the repository's own files are read"
            )
        return read_bytes(target, SuiteError, MAX_FILE_BYTES, follow_links=False)

    def _blob_bytes(self, path: str) -> bytes:
        where = one_line(self._where(path))
        listing = self._git("ls-tree", "-l", self.commit, "--", path).decode("utf-8", "replace")
        if not listing.strip():
            raise SuiteError(f"{where}: no such file in the repository")
        mode, kind, blob, size = listing.split("\t", 1)[0].split()
        if kind != "blob" or mode not in _REGULAR_MODES:
            what = _GIT_KINDS.get(mode, f"a {kind} entry")
            raise SuiteError(f"{where}: {what}, not a regular file; refused")
        if int(size) > MAX_FILE_BYTES:
            raise SuiteError(too_large(where, MAX_FILE_BYTES))
        data = self._git("cat-file", "blob", blob)
        if len(data) > MAX_FILE_BYTES:  # the size git listed, checked again on what it gave
            raise SuiteError(too_large(where, MAX_FILE_BYTES))
        return data

    def _git_holds_commit(self) -> bool:
        return self._run_git("cat-file", "-e", f"{self.commit}^{{commit}}").returncode == 0

    def _run_git(self, *args: str) -> subprocess.CompletedProcess[bytes]:
        """git `args` on the git directory (no input, bounded in time); a SuiteError if git cannot be run."""
        try:
            return subprocess.run(
                ["git", "--git-dir", str(self.repo), *args],
                stdin=subprocess.DEVNULL,
                capture_output=True,
                timeout=GIT_TIMEOUT_S,
                check=False,
            )
        except (OSError, subprocess.TimeoutExpired) as exc:
            raise SuiteError(f"{one_line(str(self.repo))}: cannot run git {args[0]} ({one_line(str(exc))})") from None

    def _git(self, *args: str) -> bytes:
        """git's output of `args` on the git directory, or a SuiteError with its first line of complaint."""
        done = self._run_git(*args)
        if done.returncode != 0:
            complaint = done.stderr.decode("utf-8", "replace").strip().splitlines()
            raise SuiteError(
                f"{one_line(str(self.repo))}: git {args[0]} failed ({one_line(complaint[0] if complaint else '')})"
            )
        return done.stdout


GIT_TIMEOUT_S = 60  # one git plumbing call on a local repository: far more than it takes
_REGULAR_MODES = ("100644", "100755")
_GIT_KINDS = {"120000": "a symbolic link", "040000": "a folder", "160000": "a submodule"}


def file_stamp(path: Path) -> int:
    """`path`'s modification time in ns (-1 if missing): the cache key that makes a rewritten suite file reload."""
    try:
        return path.stat().st_mtime_ns
    except FileNotFoundError:
        return -1


def read_json_object(path: Path, what: str, rebuild: str) -> dict[str, Any]:
    """The JSON object in `path`, or a SuiteError naming `what` is wrong (missing: how to `rebuild` it)."""
    if not os.path.lexists(path):
        raise SuiteError(f"{path}: {what} missing; rebuild it with `{rebuild}`")
    data = parse_json(read_text(path, SuiteError), str(path))
    if not isinstance(data, dict):
        raise SuiteError(f"{path}: expected a {what} (a JSON object), got {type(data).__name__}")
    return data


@contextlib.contextmanager
def malformed_file(path: str | Path, rebuild: str) -> Iterator[None]:
    """Turn what a suite file's reader raises on content it did not expect (a missing key, a value of the wrong
    type) into one SuiteError line naming the file and how to `rebuild` it; the envs' own errors pass as they are."""
    try:
        yield
    except EnvsError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
        what = f"{type(exc).__name__}: {one_line(str(exc))[:120]}"
        raise SuiteError(f"{path}: malformed ({what}); rebuild it with `{rebuild}`") from None


def parse_json(text: str, where: str) -> Any:
    """The JSON value of `text`, or a SuiteError in one line naming `where` it came from."""
    try:
        return json.loads(text)
    except (ValueError, RecursionError) as exc:  # json.JSONDecodeError is a ValueError
        raise SuiteError(f"{one_line(where)}: not valid JSON ({one_line(str(exc))})") from None


def _is_regular_file(path: Path) -> bool:
    """Whether a regular file is at `path` (False: nothing is); a SuiteError if something else is there (a folder,
    FIFO or device is never opened: reading or writing it could block or never end)."""
    try:
        info = os.stat(path)
    except FileNotFoundError:
        return False
    except OSError as exc:
        raise SuiteError(f"{one_line(str(path))}: cannot use it ({exc.strerror or type(exc).__name__})") from None
    if not stat.S_ISREG(info.st_mode):
        raise SuiteError(f"{one_line(str(path))}: not a regular file; remove it or give another --out")
    return True


def write_or_check(texts: Mapping[Path, str], check: bool, source: str) -> int:
    """Write each text to its path (saying so), or with `check` compare them with what is there; returns the
    exit status (1 if a checked file differs). `source` names where the texts came from, for the messages.
    A path holding something other than a regular file, or one that cannot be written, is a SuiteError."""
    status = 0
    for path, text in texts.items():
        exists = _is_regular_file(path)
        if check:
            same = exists and read_text(path, SuiteError) == text
            print(f"{path}: {'matches' if same else 'DIFFERS from'} {source}")
            status = status or (0 if same else 1)
            continue
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
        except OSError as exc:
            raise SuiteError(f"{one_line(str(path))}: cannot write it ({exc.strerror or type(exc).__name__})") from None
        print(f"wrote {path} ({len(text)} bytes)")
    return status
