"""The policy-value network: features vs. a plain-Python twin, shapes and masking, checkpoints, LearnedPolicy."""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

torch = pytest.importorskip("torch")

import envs  # noqa: E402
import policies  # noqa: E402
from envs.grid_tables import UNREACHABLE, reference_distance_tables  # noqa: E402
from envs.rules import MOVES, on_target_code  # noqa: E402
from envs.state import EnvState, World  # noqa: E402
from envs.validate import validate_episode  # noqa: E402
from policies.features import EXTRA_NAMES, FEATURES_VERSION, NUM_EXTRA, agent_features  # noqa: E402
from policies.network import CheckpointError, NetConfig, PolicyValueNet, load_checkpoint, save_checkpoint  # noqa: E402
from policies.pibt import reference_pibt_step  # noqa: E402
from tests.conftest import random_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def make_state(scenario: envs.Scenario, seed: int = 0) -> tuple[World, EnvState]:
    env = envs.MAPFEnv(scenario)
    env.reset(seed=seed)
    return env.world, env.get_state()


def grid_scenario(rows: int, cols: int, agents: int, seed: int) -> envs.Scenario:
    return random_scenario(np.random.default_rng(seed), rows, cols, 0.2, agents)


# --- features ----------------------------------------------------------------------------------


def reference_extra(free, goals, positions, active, radius):
    """Plain-Python twin of `agent_features`' extra columns and legal mask."""
    rows, cols = free.shape
    dist = reference_distance_tables(free, goals)
    extra, legal = [], []
    for i, (r, c) in enumerate(positions.tolist()):
        here = dist[i, r, c]
        row_legal, closer = [], []
        for a in range(5):
            nr, nc = r + MOVES[a][0], c + MOVES[a][1]
            ok = a == 0 or (0 <= nr < rows and 0 <= nc < cols and bool(free[nr, nc]))
            row_legal.append(ok)
            closer.append(1.0 if ok and dist[i, nr, nc] < here else 0.0)
        size = 2 * radius + 1
        d = 1.0 if here >= UNREACHABLE else here / (here + size)
        clip = lambda v: max(-radius, min(radius, v)) / max(radius, 1)  # noqa: E731
        extra.append(
            [
                d,
                clip(goals[i][0] - r),
                clip(goals[i][1] - c),
                *closer,
                float(r == goals[i][0] and c == goals[i][1]),
                float(active[i]),
            ]
        )
        legal.append(row_legal)
    # PIBT's proposal: active agents farthest from their goals first (ties by index), tie draws from seed 0
    order = sorted(
        (i for i in range(len(positions)) if active[i]), key=lambda i: (-dist[i, positions[i, 0], positions[i, 1]], i)
    )
    proposal = reference_pibt_step(free, dist, positions, np.asarray(active), np.array(order, dtype=np.int64), [0])
    for i, row in enumerate(extra):
        row.extend(float(a == proposal[i]) for a in range(5))
    return np.array(extra, dtype=np.float32), np.array(legal)


def test_features_on_a_hand_made_corridor():
    # row 0: . . # .   agent 0 at (0,0) -> goal (0,1); agent 1 at (1,3) -> goal (0,3); agent 2 walled in
    # row 1: . . . .   (agent 2 at (2,3), its goal (2,3): on goal)
    # row 2: # # # .
    free = np.array([[1, 1, 0, 1], [1, 1, 1, 1], [0, 0, 0, 1]], dtype=bool)
    goals = np.array([[0, 1], [0, 3], [2, 3]], dtype=np.int64)
    positions = np.array([[0, 0], [1, 3], [2, 3]], dtype=np.int64)
    world = World(free, goals, 0, 1, 10)
    state = EnvState(positions, np.array([True, True, False]), np.full(3, -1), 0, np.zeros(1, np.uint64))
    obs, extra, legal = agent_features(world, state, radius=1)
    assert obs.shape == (3, 3, 3, 3) and extra.shape == (3, NUM_EXTRA) and legal.shape == (3, 5)
    assert legal.tolist() == [
        [True, False, True, False, True],
        [True, True, True, True, False],
        [True, True, False, False, False],
    ]
    assert extra[0, 3:8].tolist() == [0, 0, 0, 0, 1]  # only "right" gets closer
    assert extra[1, 3:8].tolist() == [0, 1, 0, 0, 0]  # only "up"
    assert extra[2, 3:8].tolist() == [0, 0, 0, 0, 0] and extra[2, 8] == 1 and extra[2, 9] == 0
    assert extra[0, 0] == pytest.approx(1 / 4)  # d = 1, window 3
    assert extra[0, 10:].tolist() == [0, 0, 0, 0, 1] and extra[1, 10:].tolist() == [0, 1, 0, 0, 0]  # PIBT: go
    assert extra[2, 10:].tolist() == [1, 0, 0, 0, 0]  # finished: wait
    ref_extra, ref_legal = reference_extra(free, goals, positions, state.active, 1)
    np.testing.assert_allclose(extra, ref_extra, rtol=1e-6)
    assert np.array_equal(legal, ref_legal)
    assert len(EXTRA_NAMES) == NUM_EXTRA


def test_features_agree_with_the_reference_on_random_states():
    rng = np.random.default_rng(11)
    for k in range(20):
        sc = random_scenario(rng, int(rng.integers(3, 10)), int(rng.integers(3, 10)), 0.3, int(rng.integers(1, 6)))
        world, state = make_state(sc, seed=k)
        radius = int(rng.integers(0, 4))
        obs, extra, legal = agent_features(world, state, radius)
        ref_extra, ref_legal = reference_extra(world.free, world.goals, state.positions, state.active, radius)
        np.testing.assert_allclose(extra, ref_extra, rtol=1e-6)
        assert np.array_equal(legal, ref_legal)
        env_obs = np.zeros_like(obs)
        envs.observation.local_observations(world.free, world.goals, state.positions, state.active, radius, env_obs)
        assert np.array_equal(obs, env_obs)


# --- network shapes and masking ----------------------------------------------------------------


@pytest.mark.parametrize("agents", [1, 4, 16])
@pytest.mark.parametrize("shape", [(8, 8), (16, 16), (15, 15), (32, 20)])
def test_output_shapes_and_masking(agents, shape):
    sc = grid_scenario(*shape, agents, seed=agents * 100 + shape[0])
    world, state = make_state(sc)
    net = PolicyValueNet(NetConfig(obs_radius=3), seed=1)
    obs, extra, legal = agent_features(world, state, 3)
    with torch.inference_mode():
        logits, value = net(torch.from_numpy(obs), torch.from_numpy(extra), torch.from_numpy(legal))
    assert logits.shape == (agents, 5) and value.shape == (agents,)
    assert torch.all(logits[~torch.from_numpy(legal)] <= -1e8)
    assert torch.all(logits[torch.from_numpy(legal)] > -1e8)
    assert legal[np.arange(agents), logits.argmax(1).numpy()].all()


def test_masked_logits_never_pick_an_illegal_move():
    net = PolicyValueNet(NetConfig(obs_radius=2), seed=4)
    gen = torch.Generator().manual_seed(0)
    obs = (torch.rand(256, 3, 5, 5, generator=gen) > 0.5).float()
    extra = torch.randn(256, NUM_EXTRA, generator=gen) * 5
    legal = torch.rand(256, 5, generator=gen) > 0.6
    legal[:, 0] = True
    with torch.inference_mode():
        logits, _ = net(obs, extra, legal)
    assert legal[torch.arange(256), logits.argmax(1)].all()
    assert torch.softmax(logits, 1)[~legal].max() == 0


def test_net_is_small_and_seeded_without_touching_the_global_rng():
    before = torch.random.get_rng_state()
    a, b, c = PolicyValueNet(seed=3), PolicyValueNet(seed=3), PolicyValueNet(seed=4)
    assert torch.equal(torch.random.get_rng_state(), before)
    assert all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))
    assert not all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), c.state_dict().values()))
    assert a.num_parameters() * 4 < 400_000


def test_config_round_trips_through_a_dict():
    config = NetConfig(obs_radius=4, conv_channels=(8, 16), hidden=32)
    assert NetConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config


# --- checkpoints -------------------------------------------------------------------------------


def random_batch(radius, n=6, seed=0):
    gen = torch.Generator().manual_seed(seed)
    size = 2 * radius + 1
    legal = torch.rand(n, 5, generator=gen) > 0.4
    legal[:, 0] = True
    return (torch.rand(n, 3, size, size, generator=gen) > 0.5).float(), torch.rand(n, NUM_EXTRA, generator=gen), legal


def test_checkpoint_round_trip_gives_identical_outputs(tmp_path):
    net = PolicyValueNet(NetConfig(obs_radius=2, hidden=48), seed=9)
    save_checkpoint(tmp_path / "ck", net, extra_meta={"trained_steps": 0})
    meta = json.loads((tmp_path / "ck" / "model.json").read_text())
    assert meta["features_version"] == FEATURES_VERSION and meta["extra"] == {"trained_steps": 0}
    assert "package_version" in meta
    loaded = load_checkpoint(tmp_path / "ck")
    assert loaded.config == net.config
    batch = random_batch(2)
    with torch.inference_mode():
        for x, y in zip(net.eval()(*batch), loaded(*batch)):
            assert torch.equal(x, y)


@pytest.fixture
def checkpoint(tmp_path):
    return save_checkpoint(tmp_path / "ck", PolicyValueNet(NetConfig(obs_radius=2), seed=0))


def edit_json(path, change):
    meta = json.loads((path / "model.json").read_text())
    change(meta)
    (path / "model.json").write_text(json.dumps(meta))


def test_missing_files_are_refused(checkpoint, tmp_path):
    with pytest.raises(CheckpointError, match="not a directory"):
        load_checkpoint(tmp_path / "nowhere")
    (checkpoint / "model.pt").unlink()
    with pytest.raises(CheckpointError, match="missing model.pt"):
        load_checkpoint(checkpoint)


def test_bad_json_is_refused(checkpoint):
    (checkpoint / "model.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="not valid JSON"):
        load_checkpoint(checkpoint)


def test_unknown_and_missing_config_keys_are_named(checkpoint):
    edit_json(checkpoint, lambda m: (m["config"].pop("hidden"), m["config"].update(width=3)))
    with pytest.raises(CheckpointError, match=r"unknown keys \['width'\], missing keys \['hidden'\]"):
        load_checkpoint(checkpoint)


def test_other_features_version_is_refused(checkpoint):
    edit_json(checkpoint, lambda m: m.update(features_version=FEATURES_VERSION + 1))
    expected = f"features_version is {FEATURES_VERSION + 1}.*version {FEATURES_VERSION}"
    with pytest.raises(CheckpointError, match=expected):
        load_checkpoint(checkpoint)


def test_shape_mismatch_names_the_key_and_both_shapes(checkpoint):
    edit_json(checkpoint, lambda m: m["config"].update(hidden=32))
    with pytest.raises(CheckpointError, match=r"'joint.0.weight' has shape \(64, \d+\).*needs \(32, \d+\)"):
        load_checkpoint(checkpoint)


def test_key_mismatch_is_named(checkpoint):
    state = torch.load(checkpoint / "model.pt", weights_only=True)
    state["surplus.weight"] = state.pop("value_head.bias")
    torch.save(state, checkpoint / "model.pt")
    expected = r"missing keys \['value_head.bias'\].*unexpected keys \['surplus.weight'\]"
    with pytest.raises(CheckpointError, match=expected):
        load_checkpoint(checkpoint)


def test_corrupt_weights_are_refused(checkpoint):
    (checkpoint / "model.pt").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="not a readable torch state_dict"):
        load_checkpoint(checkpoint)


@pytest.mark.parametrize(
    "change, message",
    [
        ({"hidden": 2_000_000}, r"hidden must be in 1..4096, got 2000000"),  # was ~9.5 GB allocated first
        ({"hidden": 2e6}, "hidden must be an integer, got 2000000.0"),
        ({"obs_radius": "5"}, "obs_radius must be an integer, got '5'"),
        ({"obs_radius": 5.0}, "obs_radius must be an integer, got 5.0"),
        ({"conv_channels": [16]}, "conv_channels must hold 2 sizes"),
    ],
)
def test_sizes_and_types_read_from_model_json_are_checked_before_building(checkpoint, change, message):
    edit_json(checkpoint, lambda m: m["config"].update(change))
    with pytest.raises(CheckpointError, match=message):
        load_checkpoint(checkpoint)


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats() | st.text(max_size=6),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12,
)
CONFIG_KEYS = (
    "conv_channels",
    "extra_features",
    "extra_hidden",
    "features_version",
    "hidden",
    "obs_channels",
    "obs_radius",
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    st.dictionaries(st.sampled_from(CONFIG_KEYS), JSON_VALUES, max_size=4),
    st.sampled_from(["config", "features_version", None]),
    JSON_VALUES,
)
def test_fuzz_model_json_only_raises_checkpoint_errors(checkpoint, changes, top_key, top_value):
    """Fuzzed model.json entries: the load works (only when the file still says what the weights are) or is a
    CheckpointError, never another exception and never a net built from an unchecked size."""
    original = (checkpoint / "model.json").read_text()
    try:

        def change(meta):
            meta["config"].update(changes)
            if top_key is not None:
                meta[top_key] = top_value

        edit_json(checkpoint, change)
        try:
            net = load_checkpoint(checkpoint)
        except CheckpointError as exc:
            assert "\n" not in str(exc)
        else:
            assert net.config.obs_radius == 2 and net.config.hidden == 64
    finally:
        (checkpoint / "model.json").write_text(original)


def test_non_finite_weights_are_refused(checkpoint):
    state = torch.load(checkpoint / "model.pt", weights_only=True)
    state["value_head.bias"][0] = float("nan")
    torch.save(state, checkpoint / "model.pt")
    with pytest.raises(CheckpointError, match="'value_head.bias' holds nan or inf values"):
        load_checkpoint(checkpoint)


# --- LearnedPolicy -----------------------------------------------------------------------------


def rules(on_target="finish", max_steps=24):
    """The env rules a policy is built for; `run_episode` plays an env of the same rules."""
    return envs.EnvSettings(on_target=on_target, max_episode_steps=max_steps)


def run_episode(scenario, policy, env_seed=0):
    """Play one episode in an env of the rules the policy was built for (`policy.settings`)."""
    env = envs.MAPFEnv(scenario, **policy.settings.env_kwargs())
    env.reset(seed=env_seed)
    actions, positions, active = [], [], []
    done = False
    while not done:
        before = env.get_state()
        a = policy.act(env)
        assert a.shape == (scenario.num_agents,) and a.dtype == np.int64
        assert np.all(a[~before.active] == 0)
        targets = before.positions + MOVES[a]
        rows, cols = scenario.grid.free.shape
        inside = (targets >= 0).all(1) & (targets[:, 0] < rows) & (targets[:, 1] < cols)
        assert inside.all() and scenario.grid.free[targets[:, 0], targets[:, 1]].all(), "an illegal move"
        _, _, terminated, truncated, info = env.step(a)
        actions.append(a)
        positions.append(info["positions"])
        active.append(info["active"])
        done = terminated or truncated
    return actions, positions, active


@pytest.mark.parametrize("greedy", [True, False])
@pytest.mark.parametrize("on_target", ["finish", "nothing"])
def test_learned_policy_episodes_pass_the_validator(greedy, on_target):
    sc = envs.pogema_scenario(size=12, density=0.3, num_agents=8, seed=2)
    _, positions, active = run_episode(sc, policies.LearnedPolicy(seed=1, greedy=greedy, settings=rules(on_target)))
    validate_episode(sc.grid.free, sc.goals, sc.starts, positions, active, on_target_code(on_target))


def test_learned_policy_is_deterministic_under_a_seed(tmp_path):
    sc = envs.pogema_scenario(size=12, density=0.3, num_agents=8, seed=3)
    first = run_episode(sc, policies.LearnedPolicy(seed=5, greedy=False, settings=rules()))[0]
    policy = policies.LearnedPolicy(seed=5, greedy=False, settings=rules())
    run_episode(sc, policy)  # a previous episode must not change the next one
    assert all(np.array_equal(x, y) for x, y in zip(first, run_episode(sc, policy)[0]))
    other = run_episode(sc, policies.LearnedPolicy(seed=6, greedy=False, settings=rules()))[0]
    assert not all(np.array_equal(x, y) for x, y in zip(first, other))
    save_checkpoint(tmp_path / "ck", policies.LearnedPolicy(seed=5).net)
    from_file = run_episode(
        sc, policies.LearnedPolicy(checkpoint=tmp_path / "ck", seed=5, greedy=False, settings=rules())
    )[0]
    assert all(np.array_equal(x, y) for x, y in zip(first, from_file))


def test_evaluate_gives_legal_probabilities_and_a_value():
    sc = envs.pogema_scenario(size=10, density=0.3, num_agents=5, seed=4)
    world, state = make_state(sc)
    probs, value = policies.LearnedPolicy(seed=2).evaluate(world, state)
    _, _, legal = agent_features(world, state, 5)
    assert probs.shape == (5, 5) and probs.dtype == np.float64 and isinstance(value, float)
    np.testing.assert_allclose(probs.sum(1), 1.0)
    assert np.all(probs[~legal] == 0)


def test_learned_policy_rejects_bad_arguments(tmp_path):
    with pytest.raises(policies.PolicyError, match="not both"):
        policies.LearnedPolicy(checkpoint=tmp_path, net=PolicyValueNet())
    with pytest.raises(policies.PolicyError, match="seed"):
        policies.LearnedPolicy(seed=-1)


# --- torch stays optional ----------------------------------------------------------------------


def test_policies_import_without_torch_and_explain_the_extra():
    code = (
        "import sys; sys.modules['torch'] = None\n"
        "import policies\n"
        "assert policies.PIBTPolicy\n"
        "try:\n    policies.LearnedPolicy\n"
        "except ImportError as e:\n    print(e)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert result.returncode == 0, result.stderr
    assert "pip install mapf-hybrid[learn]" in result.stdout


def test_lazy_exports_are_the_real_objects():
    assert policies.LearnedPolicy is __import__("policies.learned").learned.LearnedPolicy
    assert policies.CheckpointError is CheckpointError and issubclass(CheckpointError, ValueError)
    with pytest.raises(AttributeError):
        policies.NoSuchThing  # noqa: B018


def test_docs_example_runs(capsys):
    import re

    text = (ROOT / "docs" / "network.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks
    for block in blocks:
        exec(compile(block, "docs/network.md", "exec"), {})
    assert "(16,) (16, 5) 16.0" in capsys.readouterr().out


# --- bounded checkpoint reads (hostile input) --------------------------------------------------

SMALL_SIZES = st.integers(1, 6)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 4), SMALL_SIZES, SMALL_SIZES, SMALL_SIZES, SMALL_SIZES, SMALL_SIZES, SMALL_SIZES)
def test_the_sizes_alone_give_the_built_nets_shapes_and_parameter_count(radius, ch, c1, c2, extra, eh, hidden):
    config = NetConfig(radius, ch, (c1, c2), extra, eh, hidden)
    net = PolicyValueNet(config)
    assert {k: tuple(v.shape) for k, v in net.state_dict().items()} == config.shapes()
    assert config.num_parameters() == net.num_parameters()
    size = 2 * radius + 1
    assert net.conv(torch.zeros(1, ch, size, size)).shape[1] == config.conv_output_size()  # the old dry pass


def test_the_shipped_nets_are_far_below_the_parameter_bound():
    from policies.network import MAX_PARAMETERS
    from policies.shipped import DAGGER_NAME, PPO_NAME, shipped_checkpoint

    for name in (None, DAGGER_NAME, PPO_NAME):
        path = shipped_checkpoint(name)
        if path is not None:
            assert load_checkpoint(path).num_parameters() * 100 < MAX_PARAMETERS


def test_a_net_of_in_bound_sizes_that_multiply_to_73_gb_is_refused(checkpoint):
    huge = {"obs_radius": 32, "conv_channels": [1, 4096], "hidden": 4096}
    edit_json(checkpoint, lambda m: m["config"].update(huge))
    with pytest.raises(CheckpointError, match=r"18,270,589,474 parameters, more than MAX_PARAMETERS"):
        load_checkpoint(checkpoint)


LAYER = st.one_of(st.integers(1, 64), st.integers(1, 4096))
SAVED = {"obs_radius": 2, "conv_channels": [16, 32], "extra_hidden": 32, "hidden": 64, "obs_channels": 3}


def twin_parameter_count(obs_radius, conv_channels, extra_hidden, hidden, obs_channels):
    """The net's parameter count written out by hand (the conv's output is c2 * (r+1)^2)."""
    c1, c2 = conv_channels
    conv = (obs_channels * 9 + 1) * c1 + (c1 * 9 + 1) * c2
    joint = (c2 * (obs_radius + 1) ** 2 + extra_hidden + 1) * hidden
    return conv + (NUM_EXTRA + 1) * extra_hidden + joint + (hidden + 1) * 6


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.integers(0, 32), LAYER, LAYER, LAYER, LAYER, st.sampled_from([3, 1, 4096]))
def test_metadata_sizes_build_nothing_the_weights_do_not_fit(checkpoint, monkeypatch, radius, c1, c2, eh, hidden, ch):
    """Any sizes within the per-field bounds: a one-line CheckpointError, no layer built (the weights are checked
    against the sizes first), and for a net over MAX_PARAMETERS not even the weights file read."""
    import policies.network as network

    sizes = {"obs_radius": radius, "conv_channels": [c1, c2], "extra_hidden": eh, "hidden": hidden, "obs_channels": ch}
    assume(sizes != SAVED)
    built, read = [], []
    monkeypatch.setattr(network.nn, "Conv2d", lambda *a, **k: built.append(a) or torch.nn.Identity())
    monkeypatch.setattr(network.nn, "Linear", lambda *a, **k: built.append(a) or torch.nn.Identity())
    real_load = torch.load
    monkeypatch.setattr(network.torch, "load", lambda *a, **k: read.append(a) or real_load(*a, **k))
    original = (checkpoint / "model.json").read_text()
    try:
        edit_json(checkpoint, lambda m: m["config"].update(sizes))
        with pytest.raises(CheckpointError) as info:
            load_checkpoint(checkpoint)
        assert "\n" not in str(info.value) and not built
        if twin_parameter_count(**sizes) > network.MAX_PARAMETERS:
            assert "MAX_PARAMETERS" in str(info.value) and not read
    finally:
        (checkpoint / "model.json").write_text(original)


def _rezip(path, entries, compression=zipfile.ZIP_STORED):
    with zipfile.ZipFile(path, "w", compression=compression) as archive:
        for name, blob in entries.items():
            archive.writestr(name, blob)


def _entries(path):
    with zipfile.ZipFile(path) as archive:
        return {name: archive.read(name) for name in archive.namelist()}


def _compressed_bomb(path):
    """A 20 MB data entry of zeros, deflated to a few KB (the file stays small)."""
    entries = _entries(path)
    name = next(n for n in entries if n.endswith("/data/0"))
    entries[name] = bytes(20 * 2**20)
    _rezip(path, entries, zipfile.ZIP_DEFLATED)
    assert path.stat().st_size < 200_000


def _declared_huge(path):
    """The central directory says a data entry unpacks to 3 GB (its bytes are unchanged)."""
    blob = bytearray(path.read_bytes())
    at = blob.index(b"PK\x01\x02")  # the first central directory record; its name follows its 46-byte header
    while not blob[at + 46 : at + 46 + int.from_bytes(blob[at + 28 : at + 30], "little")].endswith(b"/data/0"):
        at = blob.index(b"PK\x01\x02", at + 4)
    blob[at + 24 : at + 28] = (3 * 2**30).to_bytes(4, "little")  # the uncompressed size
    path.write_bytes(bytes(blob))


def _truncated(path):
    blob = path.read_bytes()
    path.write_bytes(blob[: len(blob) // 2])


def _legacy(path):
    """torch's pre-zip format, whose reader allocates whatever sizes its pickle declares."""
    torch.save(torch.load(path, weights_only=True), path, _use_new_zipfile_serialization=False)


def _too_big_a_file(path):
    path.write_bytes(path.read_bytes() + bytes(2 * 2**20))


@pytest.mark.parametrize(
    "damage, message",
    [
        (_compressed_bomb, "unpacks to 20,971,520 bytes"),
        (_declared_huge, "unpacks to 3,221,225,472 bytes"),
        (_truncated, "not a zip file"),
        (_legacy, "not a zip file"),
        (_too_big_a_file, "more than it can need"),
    ],
)
def test_a_weights_file_is_bounded_by_its_architecture_before_torch_reads_it(checkpoint, monkeypatch, damage, message):
    import policies.network as network

    damage(checkpoint / "model.pt")
    monkeypatch.setattr(network.torch, "load", lambda *a, **k: pytest.fail("torch.load ran"))
    with pytest.raises(CheckpointError, match=message) as info:
        load_checkpoint(checkpoint)
    assert "\n" not in str(info.value) and "not a readable torch state_dict" in str(info.value)


def test_an_oversized_model_json_is_refused_unread(checkpoint, monkeypatch):
    import policies.network as network

    monkeypatch.setattr(network, "MAX_META_BYTES", 100)
    with pytest.raises(CheckpointError, match=r"model.json holds \d+ bytes, more than a model.json can \(100\)"):
        load_checkpoint(checkpoint)


def test_an_adam_state_beside_a_checkpoint_is_bounded_by_its_net(tmp_path):
    from train.run import OPTIMIZER_FILE, adam, save_with_optimizer

    net = PolicyValueNet(NetConfig(obs_radius=1, conv_channels=(2, 2), hidden=4))
    path = save_with_optimizer(tmp_path / "ck", net, adam(net, 1e-3), {})
    assert adam(net, 1e-3, path).state_dict()["param_groups"]  # a saved state reads back
    entries = _entries(path / OPTIMIZER_FILE)
    pickle_name = next(name for name in entries if name.endswith("/data.pkl"))
    entries[pickle_name.removesuffix("data.pkl") + "data/99"] = bytes(20 * 2**20)  # deflated: a few KB
    _rezip(path / OPTIMIZER_FILE, entries, zipfile.ZIP_DEFLATED)
    with pytest.raises(CheckpointError, match="unpacks to"):
        adam(net, 1e-3, path)


def test_checkpoint_files_are_written_atomically(tmp_path, monkeypatch):
    """A save killed while writing the weights leaves no model.pt (an incomplete checkpoint), never a torn one."""
    import policies.network as network

    def killed(obj, file):
        Path(file).write_bytes(b"PK\x03\x04 half a file")
        raise KeyboardInterrupt

    monkeypatch.setattr(network.torch, "save", killed)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(tmp_path / "ck", PolicyValueNet(NetConfig(obs_radius=1)))
    assert sorted(p.name for p in (tmp_path / "ck").iterdir()) == []
