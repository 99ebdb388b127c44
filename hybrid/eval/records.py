"""What one episode record (a line of an `eval` folder's episodes.jsonl) must hold, checked in one place for every
reader: eval's resume, `compare`, `view --from`.

`check_record` refuses, in one line naming the file and line, a record with a field missing or of the wrong type, a
number that is not finite or out of its range (a negative map, zero agents, an ISR above 1), or rules the env does not
know (a collision rule, an on-target mode, an integer step limit >= 1 that the episode's steps stay within). A
lifelong record (on_target "restart") holds its throughput, arrivals and goal changes instead of the classic metrics
(`hybrid.eval.lifelong`). `repeated_records` names the second record of an episode. A record that passes can be
replayed without a traceback.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from types import MappingProxyType
from typing import Any

import numpy as np

from envs.rules import COLLISION_RULES, ON_TARGET_MODES
from hybrid.eval.lifelong import CLASSIC_METRICS, goal_changes_problem, is_lifelong
from hybrid.eval.tasks import EvaluationError

FIELD_TYPES: Mapping[str, tuple[type, ...]] = MappingProxyType(
    {
        "suite": (str,), "map": (int,), "agents": (int,), "algo": (str,), "seed": (int,), "CSR": (int, float),
        "ISR": (int, float), "EL": (int, float), "makespan": (int,), "SoC": (int,), "steps": (int,),
        "decision_time": (dict,), "wall_time": (int, float), "collision": (str,), "on_target": (str,),
        "max_steps": (int,),
    }
)  # fmt: skip
REQUIRED_FIELDS = tuple(FIELD_TYPES)  # what every classic record must hold
LIFELONG_FIELD_TYPES: Mapping[str, tuple[type, ...]] = MappingProxyType(
    {
        **{k: v for k, v in FIELD_TYPES.items() if k not in CLASSIC_METRICS},
        "avg_throughput": (int, float), "arrivals": (int,), "goal_changes": (dict,),
    }
)  # fmt: skip
LIFELONG_REQUIRED_FIELDS = tuple(LIFELONG_FIELD_TYPES)  # what a lifelong record (on_target "restart") holds
_RANGES: Mapping[str, tuple[float, float]] = MappingProxyType(
    {
        "map": (0, np.inf), "agents": (1, np.inf), "seed": (0, np.inf), "CSR": (0, 1), "ISR": (0, 1),
        "EL": (0, np.inf), "makespan": (0, np.inf), "SoC": (0, np.inf), "steps": (0, np.inf),
        "wall_time": (0, np.inf), "max_steps": (1, np.inf), "avg_throughput": (0, np.inf), "arrivals": (0, np.inf),
    }
)  # fmt: skip
_CHOICES: Mapping[str, Sequence[str]] = MappingProxyType(
    {"collision": tuple(COLLISION_RULES), "on_target": tuple(ON_TARGET_MODES)}
)


def _shown(value: object, width: int = 60) -> str:
    """`repr(value)`, cut to `width` characters: a hostile record's megabyte string stays a short line."""
    text = repr(value)
    return text if len(text) <= width else text[: width - 3] + "..."


def check_record(record: object, where: str) -> dict[str, Any]:
    """`record` itself when it is a whole episode record, else an EvaluationError starting with `where` (FILE:LINE).
    A lifelong record (on_target "restart") holds `LIFELONG_REQUIRED_FIELDS` instead of CSR, ISR, EL, makespan
    and SoC, its avg_throughput is its arrivals / max_steps, and its goal changes are whole
    (`hybrid.eval.lifelong`)."""
    lifelong = isinstance(record, dict) and is_lifelong(record.get("on_target"))
    types = LIFELONG_FIELD_TYPES if lifelong else FIELD_TYPES
    missing = [k for k in types if not isinstance(record, dict) or k not in record]
    if missing or not isinstance(record, dict):
        raise EvaluationError(f"{where}: not an episode record (missing {', '.join(missing)})")
    for key in types:
        why = _field_problem(key, record[key], types)
        if why:
            raise EvaluationError(f"{where}: field {key!r} is {_shown(record[key])}, {why}")
    if record["steps"] > record["max_steps"]:
        raise EvaluationError(f"{where}: {record['steps']} steps is more than its max_steps {record['max_steps']}")
    if lifelong:
        _check_lifelong(record, where)
    return record


def _check_lifelong(record: Mapping[str, Any], where: str) -> None:
    """A lifelong record's numbers agree: POGEMA's avg_throughput is arrivals / max_steps, at most one arrival
    per agent and step, and the goal changes are whole."""
    arrivals, steps, agents = record["arrivals"], record["steps"], record["agents"]
    if not np.isclose(record["avg_throughput"], arrivals / record["max_steps"], rtol=1e-9, atol=1e-12):
        raise EvaluationError(
            f"{where}: avg_throughput {record['avg_throughput']:g} is not its arrivals {arrivals} / max_steps "
            f"{record['max_steps']}"
        )
    if arrivals > agents * steps:
        raise EvaluationError(f"{where}: {arrivals} arrivals is more than {agents} agents can make in {steps} steps")
    why = goal_changes_problem(record["goal_changes"], agents, steps, arrivals)
    if why:
        raise EvaluationError(f"{where}: field 'goal_changes' is {_shown(record['goal_changes'])}: {why}")


def _field_problem(key: str, value: object, types: Mapping[str, tuple[type, ...]] = FIELD_TYPES) -> str:
    """What is wrong with `value` as field `key` of a record ("" if nothing)."""
    kinds = types[key]
    if isinstance(value, bool) or not isinstance(value, kinds) or (isinstance(value, float) and not np.isfinite(value)):
        return "not a finite " + " or ".join(k.__name__ for k in kinds)
    if key in _RANGES:
        low, high = _RANGES[key]
        if not low <= value <= high:  # type: ignore[operator]
            return f"must be in {low:g}..{high:g}" if np.isfinite(high) else f"must be >= {low:g}"
    if key in _CHOICES and value not in _CHOICES[key]:
        return "not one of " + ", ".join(_CHOICES[key])
    return ""


def record_key(record: Mapping[str, Any]) -> tuple[str, int, int, str, int]:
    """The episode a record is of: (suite, map, agents, algo label, episode seed)."""
    return (record["suite"], int(record["map"]), int(record["agents"]), record["algo"], int(record["seed"]))


def repeated_records(lines: Sequence[tuple[int, Mapping[str, Any]]]) -> list[tuple[int, str]]:
    """(line, why) for each record of `lines` ((line number, record) pairs) whose episode an earlier line holds."""
    first: dict[tuple, int] = {}
    out = []
    for lineno, record in lines:
        key = record_key(record)
        if key in first:
            out.append((lineno, f"a second record of episode {key} (the first is on line {first[key]})"))
        else:
            first[key] = lineno
    return out
