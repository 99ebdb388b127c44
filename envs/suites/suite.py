"""`Suite`: an immutable sequence of scenarios with the seeds they were made from, their rules and agent counts."""

from __future__ import annotations

import dataclasses
import json
import subprocess
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, overload

from envs.errors import EnvsError, ScenarioError
from envs.generators.pogema import pogema_scenario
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
    directory read with `git show`. What the import commands read the shipped suite files from."""

    def __init__(self, repo: str | Path, commit: str, marker: str):
        self.repo = Path(repo)
        self.commit = commit
        self._git = not (self.repo / marker).is_dir()

    def read(self, path: str) -> str:
        if not self._git:
            return (self.repo / path).read_text()
        try:
            return subprocess.run(
                ["git", "--git-dir", str(self.repo), "show", f"{self.commit}:{path}"],
                check=True,
                capture_output=True,
                text=True,
            ).stdout
        except (OSError, subprocess.CalledProcessError) as exc:
            raise SuiteError(f"cannot read {path} at {self.commit[:7]} from {self.repo}: {exc}") from None


def file_stamp(path: Path) -> int:
    """`path`'s modification time in ns (-1 if missing): the cache key that makes a rewritten suite file reload."""
    try:
        return path.stat().st_mtime_ns
    except FileNotFoundError:
        return -1


def read_json_object(path: Path, what: str, rebuild: str) -> dict[str, Any]:
    """The JSON object in `path`, or a SuiteError naming `what` is wrong (missing: how to `rebuild` it)."""
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise SuiteError(f"{path}: {what} missing; rebuild it with `{rebuild}`") from None
    except json.JSONDecodeError as exc:
        raise SuiteError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise SuiteError(f"{path}: expected a {what} (a JSON object), got {type(data).__name__}")
    return data


def write_or_check(texts: Mapping[Path, str], check: bool, source: str) -> int:
    """Write each text to its path (saying so), or with `check` compare them with what is there; returns the
    exit status (1 if a checked file differs). `source` names where the texts came from, for the messages."""
    status = 0
    for path, text in texts.items():
        if check:
            same = path.exists() and path.read_text() == text
            print(f"{path}: {'matches' if same else 'DIFFERS from'} {source}")
            status = status or (0 if same else 1)
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
            print(f"wrote {path} ({len(text)} bytes)")
    return status
