"""The imitation data: an expert's episode on a `ScenarioSpec` as dataset rows (features, action, target
distribution, discounted arrival value), and the .npz dataset files they are saved in, read back and
aggregated. Shared by train.imitate and train.search_loop."""

from __future__ import annotations

import io
import json
import math
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from envs.settings import EnvSettings
from train.common import UsageError, check_seeds_clear_of_suites
from train.scenarios import ScenarioSpec

if TYPE_CHECKING:
    from policies.base import Policy

Rows = dict[str, np.ndarray]  # a dataset: one array per key, one entry per (step, active agent)
DATASET_KEYS = ("obs", "extra", "legal", "action", "target", "value")  # what every dataset holds
# The most bytes a dataset may unpack to, its arrays together (a 200-scenario lacam dataset at radius 5 is ~0.1 GB):
# a crafted .npz whose entries declare more, or whose .npy headers declare arrays larger than their entries, is
# refused before numpy allocates anything.
MAX_DATASET_BYTES = 8 * 2**30


def expert_episode(
    spec: ScenarioSpec, expert: Policy, settings: EnvSettings, gamma: float, roll_in: Policy | None = None
) -> tuple[Rows, dict[str, float]]:
    """One expert episode on `spec` under `settings`: (the dataset rows, `envs.metrics.episode_metrics`).

    Rows: for every active agent at every step, its features, the expert's action, the target
    distribution (one-hot, or the normalised root visits where an MCTS expert's tree decided) and its
    discounted arrival value. With `roll_in` (an agent with reset/act), it moves the agents instead of
    the expert (DAgger: the expert labels the states the roll-in policy reaches; the arrivals, hence the
    values, are the roll-in's).
    """
    import envs
    from envs.grid_tables import goal_distances
    from envs.metrics import episode_metrics
    from policies.features import agent_features

    env = envs.MAPFEnv(spec.scenario(), **settings.env_kwargs())
    env.reset(seed=spec.seed)
    expert.reset()
    if roll_in is not None:
        roll_in.reset()
    dist = goal_distances(env.world.free, env.world.goals)
    rows: dict[str, list[np.ndarray]] = {k: [] for k in DATASET_KEYS if k != "value"}  # value: at the end
    step_of_row, agent_of_row = [], []
    arrival = np.full(env.world.num_agents, -1, dtype=np.int64)  # step in which each agent reached its goal
    t, done = 0, False
    while not done:
        state = env.get_state()
        obs, extra, legal = agent_features(env.world, state, settings.obs_radius, dist)
        action = np.asarray(expert.act(env), dtype=np.int64)
        target = np.zeros((len(action), 5), dtype=np.float32)
        target[np.arange(len(action)), action] = 1.0
        result = getattr(expert, "last_result", None)
        if result is not None:  # mcts: the root visit distribution where the tree decided
            visits = result.visit_counts.astype(np.float32)
            use = result.decided & (visits.sum(axis=1) > 0)
            target[use] = visits[use] / visits[use].sum(axis=1, keepdims=True)
        moved = action if roll_in is None else np.asarray(roll_in.act(env), dtype=np.int64)
        active = np.asarray(state.active, dtype=bool)
        for key, value in (("obs", obs), ("extra", extra), ("legal", legal), ("action", action), ("target", target)):
            rows[key].append(value[active])
        step_of_row.append(np.full(int(active.sum()), t, dtype=np.int64))
        agent_of_row.append(np.flatnonzero(active))
        _, _, terminated, truncated, _ = env.step(moved)
        arrival[active & ~np.asarray(env.get_state().active, dtype=bool)] = t
        t, done = t + 1, terminated or truncated
    out = {k: np.concatenate(v) for k, v in rows.items()}
    out["obs"] = out["obs"].astype(np.uint8)  # 0/1 planes: a quarter of the bytes, compresses well
    out["value"] = arrival_values(arrival, np.concatenate(agent_of_row), np.concatenate(step_of_row), gamma)
    out["scenario_seed"] = np.full(len(out["action"]), spec.seed, dtype=np.int64)
    final = env.get_state()
    return out, episode_metrics(final.arrival, final.step, settings.max_episode_steps)


def arrival_values(arrival: np.ndarray, agent: np.ndarray, step: np.ndarray, gamma: float) -> np.ndarray:
    """Per-row value target: gamma ** (arrival step - row step) of the row's agent, 0 if it never arrived."""
    when = arrival[agent]
    return np.where(when >= 0, float(gamma) ** np.maximum(when - step, 0), 0.0).astype(np.float32)


def concat_rows(parts: list[Rows]) -> Rows:
    """The rows of `parts` (datasets with the same keys) one after another."""
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def save_dataset(path: Path, rows: Rows, meta: dict[str, Any]) -> None:
    """`rows` as a compressed .npz at `path`, with `meta` as JSON in its "meta" entry."""
    arrays: dict[str, Any] = {"meta": np.array(json.dumps(meta)), **rows}
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)


def load_dataset(path: Path, radius: int) -> tuple[Rows, dict[str, Any]]:
    """(rows, metadata) of the dataset at `path`; UsageError unless it is one, of radius-`radius` views and
    seeds clear of the suites'."""
    try:
        with np.load(io.BytesIO(checked_npz(path))) as npz:
            data = {k: npz[k] for k in npz.files if k != "meta"}
            meta = json.loads(str(npz["meta"])) if "meta" in npz.files else {}
    except (OSError, ValueError, TypeError, AttributeError, zipfile.BadZipFile, RecursionError) as exc:  # not an .npz
        raise UsageError(f"{path} is not an imitation dataset (.npz): cannot read it ({type(exc).__name__})") from None
    if not isinstance(meta, dict):
        raise UsageError(f"{path} is not an imitation dataset: its meta entry is not a JSON object")
    missing = set(DATASET_KEYS) - set(data)
    if missing:
        raise UsageError(f"{path} is not an imitation dataset: missing arrays {sorted(missing)}")
    if data["obs"].shape[-1] != 2 * radius + 1:
        raise UsageError(f"{path} holds radius-{(data['obs'].shape[-1] - 1) // 2} views, but --radius is {radius}")
    check_seeds_clear_of_suites(np.unique(data.get("scenario_seed", np.empty(0, np.int64))))
    return data, meta


def read_header_2(member: Any) -> tuple[tuple[int, ...], bool, np.dtype]:
    """numpy's .npy header reader for format 2.0 (numpy writes 1.0 unless a header is too long)."""
    return np.lib.format.read_array_header_2_0(member)


def checked_npz(path: Path) -> bytes:
    """The bytes of the .npz at `path`, bounded before numpy reads it: the zip's entries unpack to at most `limit`
    bytes in all (`policies.network.checked_zip`) and every .npy header declares an array that fits its entry (numpy
    allocates the declared shape before reading the data); a one-line `UsageError` otherwise."""
    from policies.network import CheckpointError, checked_zip

    what = f"{path} is not an imitation dataset (.npz)"
    try:
        data = checked_zip(path, MAX_DATASET_BYTES, what)
    except CheckpointError as exc:
        raise UsageError(str(exc)) from None
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            for entry in archive.infolist():
                with archive.open(entry) as member:
                    version = np.lib.format.read_magic(member)
                    header = np.lib.format.read_array_header_1_0 if version == (1, 0) else read_header_2
                    shape, _, dtype = header(member)
                    room = entry.file_size - member.tell()  # the bytes after the header: the array's data
                if math.prod(shape) * dtype.itemsize > room:
                    raise UsageError(
                        f"{what}: its entry {entry.filename!r} declares a {shape} {dtype} array, larger than the "
                        f"{room:,} bytes of data it holds"
                    )
    except (OSError, ValueError, TypeError, zipfile.BadZipFile) as exc:
        raise UsageError(f"{what}: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}") from None
    return data


def aggregate_datasets(data: Rows, meta: dict[str, Any], path: Path, added: list[Path], radius: int) -> Rows:
    """`data` (read from or built at `path`, described by `meta`) with the rows of the `added` datasets appended.

    Every file must exist, appear once, hold the same arrays and share `meta`'s discount (the value targets of
    two discounts do not mix); their scenarios may overlap (another roll-in visits other states)."""
    parts = [data]
    seen = {path.resolve()}
    for extra in added:
        if not extra.is_file():
            raise UsageError(f"--add-dataset {extra} does not exist")
        if extra.resolve() in seen:
            raise UsageError(f"--add-dataset {extra} is named twice (or is --dataset itself)")
        seen.add(extra.resolve())
        rows, extra_meta = load_dataset(extra, radius)
        if set(rows) != set(data):
            raise UsageError(f"--add-dataset {extra} holds arrays {sorted(rows)}, {path} holds {sorted(data)}")
        gammas = (meta.get("gamma"), extra_meta.get("gamma"))
        if None not in gammas and gammas[0] != gammas[1]:
            raise UsageError(f"--add-dataset {extra} has value targets for gamma {gammas[1]}, {path} for {gammas[0]}")
        parts.append(rows)
    return concat_rows(parts)
