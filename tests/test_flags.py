"""train.flags: a frozen dataclass is a training script's command line. Every field is one flag of the type its
annotation says, with its default, and every number outside its bounds (or not finite) is a one-line error,
exit 2, at parse time; each of the five scripts keeps its flags (names, defaults, choices) and bounds them."""

from __future__ import annotations

import dataclasses
import importlib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from train import flags
from train.flags import MAX_INT, SEED_BOUNDS, flag, parse


@dataclass(frozen=True, kw_only=True)
class Toy:
    out: Path = flag(help="required: no default")
    count: int = flag(3, help="a count", bounds=(1, 10))
    rate: float = flag(0.5, help="a rate", bounds=(0, 1), low_open=True)
    free: float = flag(0.0, help="any finite float")
    kind: Literal["a", "b"] = flag("a", help="a choice")
    name: str | None = flag(None, help="optional")
    quiet: bool = flag(False, help="store_true")
    colour: bool = flag(True, help="--colour / --no-colour")
    pair: tuple[int, int] = flag((1, 2), help="exactly two", bounds=(0, None))
    many: tuple[int, ...] = flag((7,), help="one or more")
    each: tuple[str, ...] = flag((), help="one per use", repeat=True)


def _refused(cls: type, argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as info:
        parse(cls, argv, prog="toy")
    err = capsys.readouterr().err
    assert info.value.code == 2 and err.count("\n") == 1 and "error:" in err, err
    return err


def test_every_annotation_kind_parses_to_the_dataclass():
    assert parse(Toy, ["--out", "x"], prog="toy") == Toy(out=Path("x"))
    args = parse(
        Toy,
        ["--out", "x", "--count", "10", "--rate", "1", "--free", "-3.5", "--kind", "b", "--name", "n", "--quiet"]
        + ["--no-colour", "--pair", "0", "9", "--many", "4", "5", "6", "--each", "p", "--each", "q"],
        prog="toy",
    )
    assert args == Toy(
        out=Path("x"),
        count=10,
        rate=1.0,
        free=-3.5,
        kind="b",
        name="n",
        quiet=True,
        colour=False,
        pair=(0, 9),
        many=(4, 5, 6),
        each=("p", "q"),
    )
    assert isinstance(args.out, Path) and isinstance(args.pair, tuple)
    with pytest.raises(dataclasses.FrozenInstanceError):
        args.count = 4  # type: ignore[misc]


@pytest.mark.parametrize(
    "argv",
    [
        [],  # --out is required
        ["--count", "0"],
        ["--count", "11"],
        ["--count", "2.5"],
        ["--rate", "0"],  # low_open
        ["--rate", "nan"],
        ["--free", "inf"],
        ["--kind", "c"],
        ["--pair", "1"],
        ["--pair", "-1", "2"],
        ["--many"],
        ["--unknown", "1"],
    ],
)
def test_a_bad_value_is_one_line_exit_2(argv, capsys):
    _refused(Toy, argv if argv == [] else ["--out", "x", *argv], capsys)


@settings(max_examples=60, deadline=None)
@given(value=st.one_of(st.integers(), st.floats(allow_nan=True, allow_infinity=True)))
def test_a_number_is_parsed_exactly_when_it_is_finite_and_in_its_bounds(value):
    """The class: any int (of any size) or float, in range or not; never a traceback."""
    for kind, low, high, low_open in ((int, 1, 10, False), (float, 0.0, 1.0, True), (int, -MAX_INT, MAX_INT, False)):
        if kind is int and not isinstance(value, int):
            continue
        check = flags.bounded(kind, low, high, low_open=low_open)
        number = value if kind is int else float(repr(value))  # what the flag's text means
        finite = kind is int or math.isfinite(number)
        inside = finite and low <= number <= high and not (low_open and number == low)
        try:
            parsed = check(repr(value))
        except flags.argparse.ArgumentTypeError as exc:
            assert not inside and "\n" not in str(exc)
        else:
            assert inside and (parsed == number or math.isnan(number))


SCRIPTS = ["imitate", "order_search", "ppo", "rollout_imitate", "search_loop"]


def _script(name: str):
    """The train.NAME module (train.ppo needs torch and SB3)."""
    if name == "ppo":
        pytest.importorskip("stable_baselines3")
    return importlib.import_module(f"train.{name}")


@pytest.mark.parametrize("name", SCRIPTS)
def test_each_scripts_defaults_are_its_dataclass_defaults(name):
    module = _script(name)
    assert module.build_parser().parse(["--out", "x"]) == module.Args(out=Path("x"))


def _bounded_int_fields(cls: type) -> list[tuple[str, int, int]]:
    return [
        (f.name, int(f.metadata["bounds"][0]), int(f.metadata["bounds"][1] or MAX_INT))
        for f in dataclasses.fields(cls)
        if f.metadata["bounds"] is not None and f.type in ("int", "int | None") and f.metadata["bounds"][0] is not None
    ]


@pytest.mark.parametrize("name", SCRIPTS)
def test_each_scripts_int_flags_refuse_one_past_their_bounds(name, capsys):
    module = _script(name)
    fields = _bounded_int_fields(module.Args)
    assert any(field == "seed" for field, _, _ in fields)
    for field, low, high in fields:
        flag_name = "--" + field.replace("_", "-")
        for value in (low - 1, high + 1):
            err = _refused(module.Args, ["--out", "x", flag_name, str(value)], capsys)
            assert flag_name in err


@pytest.mark.parametrize("name", ["imitate", "ppo", "search_loop"])
def test_the_radius_is_bounded_by_the_nets_at_parse_time(name, capsys):
    from policies.features import MAX_RADIUS

    module = _script(name)
    assert module.build_parser().parse(["--out", "x", "--radius", str(MAX_RADIUS)]).radius == MAX_RADIUS
    assert "[0, 32]" in _refused(module.Args, ["--out", "x", "--radius", str(MAX_RADIUS + 1)], capsys)


@pytest.mark.parametrize("name", SCRIPTS)
def test_seeds_are_bounded_for_every_generator_they_seed(name, capsys):
    module = _script(name)
    field = next(f for f in dataclasses.fields(module.Args) if f.name == "seed")
    assert field.metadata["bounds"] == SEED_BOUNDS
    _refused(module.Args, ["--out", "x", "--seed", str(2**31)], capsys)


# Every flag each script had before its flags became a dataclass (the names tests, docs and runs' recorded
# commands use); a flag may be added, none may go.
FLAG_NAMES = {
    "imitate": "add-dataset address backend batch-size checkpoint-every collision conv-channels dataset epochs expert "
    "gamma hidden labmaze-fraction logdir lr max-agents max-density max-size max-steps mcts-checkpoint "
    "mcts-iterations mcts-preset min-agents min-density min-size out quiet radius resume reuse-dataset roll-in "
    "scenarios seed seed-start threads val-scenarios value-weight workers",
    "order_search": "elite force generations heldout instances labmaze-fraction max-agents max-density max-size "
    "min-agents min-density min-size no-progress node-limit out population seed seed-start sigma start workers",
    "ppo": "batch-size checkpoint-every clip-range collision curriculum ent-coef eval-episodes eval-maps gae-lambda "
    "gamma init labmaze-fraction logdir lr max-agents max-density max-size max-steps min-agents min-density "
    "min-size n-epochs n-steps others out quiet radius resume seed seed-count seed-start shaping shared slots "
    "threads timesteps",
    "rollout_imitate": "collision episodes eval-episodes expert iterations labmaze-fraction max-agents max-density "
    "max-size max-steps min-agents min-density min-size no-progress on-target out seed seed-start",
    "search_loop": "address backend batch-size collision epochs gamma init iterations logdir lr max-agents "
    "max-density max-size max-steps min-agents min-density min-size out preset quiet radius resume rounds "
    "scenarios seed seed-start threads value-weight window workers",
}


@pytest.mark.parametrize("name", SCRIPTS)
def test_every_flag_a_script_had_is_still_there(name):
    parser = _script(name).build_parser()
    have = {o[2:] for a in parser._actions for o in a.option_strings if o.startswith("--")}
    assert set(FLAG_NAMES[name].split()) <= have


def test_a_run_stopped_under_a_training_script_is_one_line_exit_1(capsys):
    from hybrid.errors import RunStopped
    from train.common import run_main

    @dataclass(frozen=True)
    class Args:
        steps: int = flag(3, help="steps")

    def body(args: Args) -> int:
        raise RunStopped("Ray stopped under this run (LocalRayletDiedError); rerun the same command to resume")

    assert run_main(flags.parser_for(Args, "train.demo"), [], lambda args: None, body) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("train.demo: error: Ray stopped")
