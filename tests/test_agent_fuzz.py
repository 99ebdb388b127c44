"""Hostile input to the agent interface: `act` on the joint dict and on POGEMA's list of per-agent dicts,
`act_parallel` on PettingZoo's per-agent dict, and `predict`. Whatever is changed, only the project's own error
types escape, each with a one-line message, or the answer is a valid joint action (docs/agents.md, "Bad input").

The validation is shared (`envs.mapf_observation`'s `SceneReader`, `integer_cells`, `stack_cells`), so the fuzz
drives two cheap agents; `test_every_algorithm_refuses_shared_cells_and_acts_for_an_empty_team` checks every
algorithm name on one hostile observation and on the empty team.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import envs
import hybrid
from envs.errors import EnvsError
from envs.mapf_observation import PER_AGENT_KEYS, ObservationError, agent_view, pogema_list
from hybrid.errors import HybridError
from policies.base import PolicyError

OWN_ERRORS = (EnvsError, PolicyError, HybridError)
KEYS = ("obstacles", "agents", "xy", "target_xy", "global_obstacles", "global_xy", "global_target_xy", "active", "step")
N = 4
FUZZ = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _observations() -> list[dict[str, Any]]:
    """Two joint observations of one small env (step 0 and step 1), as plain dicts."""
    env = envs.MAPFEnv(envs.load_suite("cooperative-16x16")[1].first(N), observation_type="MAPF")
    first, _ = env.reset(seed=0)
    second, *_ = env.step(np.zeros(N, dtype=np.int64))
    return [dict(first), dict(second)]


OBSERVATIONS = _observations()
AGENTS = {name: hybrid.make_agent(name, seed=0) for name in ("pibt", "random")}


def _near(value: np.ndarray, draw: Any) -> Any:
    """`value` changed a little: one entry shifted or made fractional, NaN or huge, the dtype or shape changed."""
    array = np.array(value, copy=True)
    how = draw(st.sampled_from(["shift", "fraction", "nan", "huge", "dtype", "drop", "extra", "scalar", "list"]))
    if how == "scalar":
        return array.reshape(-1)[0].item() if array.size else 0
    if how == "list":
        return array.tolist()
    if how == "drop":
        return array[:-1] if array.ndim else array
    if how == "extra":
        return np.concatenate([array, array[:1]]) if array.ndim else np.stack([array, array])
    if how == "dtype":
        with np.errstate(invalid="ignore", over="ignore"):
            return array.astype(draw(st.sampled_from([np.float32, np.uint8, np.bool_, np.int16, str, object])))
    if array.size == 0:
        return array
    flat = array.astype(np.float64).reshape(-1)
    k = draw(st.integers(0, flat.size - 1))
    flat[k] = {"shift": flat[k] + draw(st.integers(-30, 30)), "fraction": flat[k] + 0.5, "nan": np.nan, "huge": 1e30}[
        how
    ]
    return flat.reshape(array.shape).astype(array.dtype) if how == "shift" else flat.reshape(array.shape)


JUNK = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**70), 2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=4),
    st.lists(st.integers(-3, 30), max_size=5),
    st.lists(st.lists(st.integers(-3, 30), max_size=3), max_size=5),  # ragged, mostly
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
    st.builds(lambda shape: np.zeros(shape), st.lists(st.integers(0, 3), max_size=3).map(tuple)),
    st.just(np.array([])),
    st.just(True),
)


@st.composite
def hostile_value(draw: Any, original: Any) -> Any:
    """Junk, or the original value changed a little (the more searching case: almost right)."""
    numeric = isinstance(original, np.ndarray) and original.dtype.kind in "biuf"
    return _near(original, draw) if numeric and draw(st.booleans()) else draw(JUNK)


def _check(call: Any) -> Any:
    """`call()`'s result, or None if it raised one of the project's errors with a one-line message."""
    try:
        return call()
    except OWN_ERRORS as exc:
        assert "\n" not in str(exc) and str(exc), f"{type(exc).__name__} message not one line: {str(exc)!r}"
        return None
    except Exception as exc:  # noqa: BLE001 - the point of the test: anything else is a defect
        pytest.fail(f"{type(exc).__name__} escaped: {exc}")


def _valid_action(action: Any, n: int) -> None:
    assert isinstance(action, np.ndarray) and action.dtype == np.int64 and action.shape == (n,)
    assert ((action >= 0) & (action <= 4)).all()


@st.composite
def mutated_joint(draw: Any) -> dict[str, Any]:
    """A joint observation with one to three keys replaced, removed or added."""
    obs = dict(draw(st.sampled_from(OBSERVATIONS)))
    for _ in range(draw(st.integers(1, 3))):
        key = draw(st.sampled_from(KEYS + ("junk",)))
        if draw(st.integers(0, 4)) == 0:
            obs.pop(key, None)
        else:
            obs[key] = draw(hostile_value(obs.get(key, 0)))
    return obs


@st.composite
def mutated_list(draw: Any) -> Any:
    """POGEMA's list of per-agent dicts with one agent's dict changed, the list cut or extended, or a non-dict."""
    views = pogema_list(draw(st.sampled_from(OBSERVATIONS)))
    if draw(st.booleans()):  # POGEMA's own list: no active and step
        views = [{k: v for k, v in view.items() if k not in ("active", "step")} for view in views]
    i = draw(st.integers(0, len(views) - 1))
    how = draw(st.sampled_from(["value", "drop_key", "drop_agent", "extra_agent", "not_a_dict"]))
    if how == "value":
        key = draw(st.sampled_from(sorted(views[i])))
        views[i] = {**views[i], key: draw(hostile_value(views[i][key]))}
    elif how == "drop_key":
        key = draw(st.sampled_from(sorted(views[i])))
        views[i] = {k: v for k, v in views[i].items() if k != key}
    elif how == "drop_agent":
        del views[i]
    elif how == "extra_agent":
        views.append(dict(views[i]))
    else:
        views[i] = draw(JUNK)
    return views


@pytest.mark.parametrize("name", AGENTS)
@FUZZ
@given(obs=mutated_joint())
def test_act_on_a_mutated_joint_observation_raises_only_our_errors(name, obs):
    agent = AGENTS[name]
    agent.reset()
    action = _check(lambda: agent.act(obs))
    if action is not None:
        _valid_action(action, len(np.asarray(obs["global_xy"])))


@pytest.mark.parametrize("name", AGENTS)
@FUZZ
@given(views=mutated_list())
def test_act_on_a_mutated_pogema_list_raises_only_our_errors(name, views):
    agent = AGENTS[name]
    agent.reset()
    action = _check(lambda: agent.act(views))
    if action is not None:
        _valid_action(action, len(views))


@st.composite
def mutated_parallel(draw: Any) -> Any:
    """PettingZoo's `{"agent_i": view}` with a name, a view or one of its keys changed, or agents left out."""
    obs = draw(st.sampled_from(OBSERVATIONS))
    views = {f"agent_{i}": agent_view(obs, i) for i in range(N)}
    name = draw(st.sampled_from(sorted(views)))
    how = draw(st.sampled_from(["value", "drop_key", "drop_agent", "rename", "not_a_dict"]))
    if how == "value":
        key = draw(st.sampled_from(KEYS))
        views[name] = {**views[name], key: draw(hostile_value(views[name][key]))}
    elif how == "drop_key":
        key = draw(st.sampled_from(KEYS))
        views[name] = {k: v for k, v in views[name].items() if k != key}
    elif how == "drop_agent":
        del views[name]
    elif how == "rename":
        views[draw(st.sampled_from(["agent_9", "agent_01", "agent_-1", "agent", "Agent_1", "agent_٣"]))] = views.pop(
            name
        )
    else:
        views[name] = draw(JUNK)
    return views


@pytest.mark.parametrize("name", AGENTS)
@FUZZ
@given(views=mutated_parallel())
def test_act_parallel_on_mutated_views_raises_only_our_errors(name, views):
    agent = AGENTS[name]
    agent.reset()
    actions = _check(lambda: agent.act_parallel(views))
    if actions is not None:
        assert set(actions) <= set(views) and all(isinstance(a, int) and 0 <= a <= 4 for a in actions.values())


@FUZZ
@given(obs=st.one_of(mutated_joint(), st.sampled_from(OBSERVATIONS)), start=st.one_of(JUNK, st.just(np.array([True]))))
def test_predict_on_mutated_input_raises_only_our_errors(obs, start):
    agent = AGENTS["pibt"]
    batch = {key: np.asarray(value)[None] if isinstance(value, np.ndarray) else value for key, value in obs.items()}
    for observation in (obs, batch):
        agent.reset()
        result = _check(lambda observation=observation: agent.predict(observation, episode_start=start))
        if result is not None:
            assert result[1] is None and result[0].dtype == np.int64


def test_the_reported_inputs_get_one_line_errors():
    """The cases of the issue, one by one, with the message each gets."""
    agent = AGENTS["pibt"]
    obs = OBSERVATIONS[1]
    views = pogema_list(obs)
    parallel = {f"agent_{i}": agent_view(obs, i) for i in range(N)}
    shared = obs["global_xy"].copy()
    shared[:] = shared[0]
    cases = [
        (
            lambda: agent.act(views[:2] + [{k: v for k, v in views[2].items() if k != "global_xy"}] + views[3:]),
            "agent 2's observation lacks global_xy",
        ),
        (lambda: agent.act({**obs, "global_xy": [[1, 2], [3]] + [[5, 5]] * (N - 2)}), "global_xy must be an array"),
        (lambda: agent.act({**obs, "global_target_xy": 7}), r"global_target_xy must have shape \(n, 2\)"),
        (lambda: agent.act({**obs, "global_xy": shared}), "agents 0 and 1 are both active on cell"),
        (lambda: agent.act([{**view, "global_xy": shared[0]} for view in views]), "agents 0 and 1 are both active"),
        (lambda: agent.act({**obs, "step": np.arange(30).reshape(5, 6)}), "step must be one non-negative integer"),
        (
            lambda: agent.act_parallel(
                {**parallel, "agent_1": {**parallel["agent_1"], "global_xy": np.array([5.5, 6])}}
            ),
            "agent_1's global_xy must hold integer cells",
        ),
        (lambda: agent.act_parallel({**parallel, "agent_1": {**parallel["agent_1"], "active": True}}), None),
        (
            lambda: agent.act_parallel({"agent_0": {k: v for k, v in parallel["agent_0"].items() if k != "step"}}),
            "agent_0's observation lacks step",
        ),
        (
            lambda: agent.act_parallel({**parallel, "agent_0": {**parallel["agent_0"], "active": True}}),
            r"agent_0's active must be \(n,\) flags",
        ),
        (lambda: agent.predict(obs, episode_start=np.array([])), "episode_start must be one flag"),
    ]
    for call, message in cases:
        agent.reset()
        if message is None:  # a bool in another agent's view, which act_parallel does not read: acts
            assert isinstance(call(), dict)
            continue
        with pytest.raises((ObservationError, PolicyError), match=message) as caught:
            call()
        assert "\n" not in str(caught.value)
    multi = ObservationError("a message\nwith [[1 2]\n [3 4]] inside")
    assert str(multi) == "a message with [[1 2] [3 4]] inside"


def test_act_and_act_parallel_refuse_fractional_cells_alike():
    agent = AGENTS["pibt"]
    obs = OBSERVATIONS[1]
    fractional = obs["global_xy"].astype(np.float64)
    fractional[1, 0] += 0.25
    messages = []
    for call in (
        lambda: agent.act({**obs, "global_xy": fractional}),
        lambda: agent.act([{**agent_view(obs, i), "global_xy": fractional[i]} for i in range(N)]),
        lambda: agent.act_parallel(
            {f"agent_{i}": {**agent_view(obs, i), "global_xy": fractional[i]} for i in range(N)}
        ),
    ):
        agent.reset()
        with pytest.raises(ObservationError, match="global_xy must hold integer cells") as caught:
            call()
        messages.append(str(caught.value))
    assert len(messages) == 3
    whole = obs["global_xy"].astype(np.float64)  # integral floats are cells in every form
    expected = hybrid.make_agent("pibt", seed=0).act(obs)
    agent.reset()
    assert np.array_equal(agent.act({**obs, "global_xy": whole}), expected)


def _empty_team(obs: dict[str, Any]) -> dict[str, Any]:
    return {key: (value[:0] if key in PER_AGENT_KEYS or key == "active" else value) for key, value in obs.items()}


@pytest.mark.parametrize("name", hybrid.algorithm_names())
def test_every_algorithm_refuses_shared_cells_and_acts_for_an_empty_team(name):
    spec = f"{name}:iterations=8" if name in hybrid.PRESETS else name
    agent = hybrid.make_agent(spec, seed=0)
    obs = OBSERVATIONS[0]
    four = obs["global_xy"].copy()
    four[:] = four[2]  # four active agents on one cell
    with pytest.raises(ObservationError, match="agents 0 and 1 are both active on cell") as caught:
        agent.act({**obs, "global_xy": four})
    assert "\n" not in str(caught.value)
    empty = _empty_team(obs)
    for step in (0, 1):
        action = agent.act({**empty, "step": np.array([step])})
        assert action.dtype == np.int64 and action.shape == (0,)
    actions, state = agent.predict({key: np.asarray(value)[None] for key, value in empty.items()}, episode_start=True)
    assert actions.shape == (1, 0) and state is None
    assert agent.act_parallel({}) == {}
    agent.act(obs)  # and it goes on acting for a real team
