"""Hostile input to `mapf-hybrid view` and `render` (issue 24): every string that reaches the page (the title, suite
and map names, labels, rules) shows as text and runs nothing, in Chromium too; broken, out-of-range or repeated
records of an eval folder are refused in one line by `view --from` as by eval's resume (one shared check,
hybrid.eval.records); an output place that cannot be written is one line, before any episode is played."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path
from types import SimpleNamespace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import envs
from envs.suites import suite_instance
from hybrid.eval import cli
from hybrid.eval.evaluate import (
    EvalPlan,
    EvaluationError,
    load_named_suite,
    register_suite,
    run_evaluation,
    unregister_suite,
)
from hybrid.eval.viewer import trace_episode, viewer_data, viewer_html

SUITE = "labmaze-15x15"
MARK = "document.body.dataset.owned=6*7"  # run, it leaves data-owned="42" on <body>; as text it is only this
HOSTILE = (
    f'<img src=x onerror="{MARK}">',
    f"</script><script>{MARK}</script>",
    f'<svg onload="{MARK}">',
    f"<!--<script>{MARK}</script>-->",
    f'"\'><iframe srcdoc="<script>{MARK}</script>">',
    "__DATA__ __SCRIPT__ __TITLE__",
    "&lt;b&gt; &amp; &#60;",
    "line\u2028sep\u2029par",
)


@pytest.fixture(scope="module")
def trace():
    scenario = suite_instance(load_named_suite(SUITE), 0, 4)
    return trace_episode(scenario, "pibt", envs.EnvSettings(), 4)


def hostile_traces(trace, label: str = "pibt", rule: str = "finish") -> list:
    """Copies of `trace` whose label and rules are the strings given (rules as free text, not validated)."""
    rules = SimpleNamespace(collision=rule, on_target=rule, max_episode_steps=64)
    return [dataclasses.replace(trace, label=label, settings=rules)]


class _Page(HTMLParser):
    """The start tags of a page, the text inside each element with a class or id, and the script bodies."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.tags: list[str] = []
        self.texts: dict[str, list[str]] = {}
        self.scripts: list[str] = []
        self._open: list[str | None] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        names = dict(attrs)
        self._open.append(names.get("id") or names.get("class") or tag)
        self.texts.setdefault(self._open[-1], []).append("")

    def handle_endtag(self, tag):
        if self._open:
            self._open.pop()

    def handle_data(self, data):
        if self._open:
            self.texts[self._open[-1]][-1] += data
            if self.tags and self.tags[-1] == "script" and self._open[-1] == "episode-data":
                self.scripts.append(data)


def parse(page: str) -> _Page:
    parser = _Page()
    parser.feed(page)
    return parser


@settings(max_examples=60, deadline=None)
@given(title=st.text(), label=st.text(), rule=st.text())
def test_any_string_in_any_field_leaves_the_page_structure_and_data_intact(trace, title, label, rule):
    traces = hostile_traces(trace, label, rule)
    page = viewer_html(traces, title)
    plain = parse(viewer_html(hostile_traces(trace), "t"))
    seen = parse(page)
    assert seen.tags == plain.tags  # no element added or lost: nothing was read as markup
    data = re.search(r'<script id="episode-data" type="application/json">(.*?)</script>', page, re.S).group(1)
    assert not set(data) & set("<>&\u2028\u2029")
    assert json.loads(data) == json.loads(json.dumps(viewer_data(traces, title)))
    assert seen.texts["title"] == [title, title]  # <title> and <h1>: the title itself, not what it names
    assert [json.loads(seen.scripts[0])["panes"][0][k] for k in ("label", "rules")] == [
        label,
        f"{rule}, on_target={rule}, 64 steps",
    ]


# --- in a real browser ----------------------------------------------------------------------------------


def browser() -> str | None:
    return next((path for path in map(shutil.which, ("chromium", "chromium-browser", "google-chrome")) if path), None)


needs_browser = pytest.mark.skipif(browser() is None, reason="no headless browser: install Debian's chromium")


def dump(page: Path) -> str:
    """The DOM after the page ran (headless Chromium, its virtual clock run 3 s on: an onerror or onload fires)."""
    done = subprocess.run(
        [browser(), "--headless", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=3000", "--dump-dom",
         page.as_uri()],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert "<body" in done.stdout, done.stderr[-2000:]
    return done.stdout


def assert_ran_nothing(dom: str) -> None:
    assert "data-owned" not in dom and "<iframe" not in dom and "<img" not in dom and "<svg" not in dom, dom[:3000]
    probe = json.loads(parse(dom).texts["probe"][0])
    assert probe["errors"] == [], probe["errors"]


@needs_browser
@pytest.mark.slow
@pytest.mark.parametrize("field", ["title", "label", "rule"])
def test_in_chromium_hostile_strings_show_as_text_and_run_nothing(trace, tmp_path, field):
    traces = hostile_traces(trace)
    if field in ("label", "rule"):
        traces = [t for text in HOSTILE for t in hostile_traces(trace, **{field: text})]
    title = " | ".join(HOSTILE) if field == "title" else "t"
    page = tmp_path / "hostile.html"
    page.write_text(viewer_html(traces, title), encoding="utf-8")
    dom = dump(page)
    assert_ran_nothing(dom)
    shown = parse(dom)
    assert shown.texts["title"] == [title, title]
    if field == "label":
        assert shown.texts["pane-title"] == list(HOSTILE)
    if field == "rule":
        rules = [text for text in shown.texts["metrics"] if text.startswith("seed ")]
        assert rules == [f"seed {trace.seed}; {text}, on_target={text}, 64 steps" for text in HOSTILE]


@needs_browser
@pytest.mark.slow
def test_in_chromium_a_hostile_checkpoint_folder_and_suite_name_through_eval_and_view(tmp_path, capsys):
    """The issue's case end to end: `linear:checkpoint=DIR` with markup in DIR, on a suite named with markup, played
    by `eval` and shown by `view EVAL_DIR`: the page shows both names as text and runs nothing."""
    checkpoint = tmp_path / f'<img src=x onerror="{MARK}">'
    shutil.copytree(Path(envs.__file__).parent.parent / "policies" / "data" / "linear-v1", checkpoint)
    suite = f'<svg onload="{MARK}">'
    label = f"linear:checkpoint={checkpoint}"
    out, page = tmp_path / "run", tmp_path / "view.html"
    argv = ["eval", "--suite", suite, "--agents", "3", "--algos", "pibt", label, "--no-progress", "--out", str(out)]
    register_suite(suite, lambda: load_named_suite(SUITE)[:1])
    try:
        assert cli.main(argv) == 0
        assert cli.main(["view", str(out), "--out", str(page)]) == 0, capsys.readouterr().err
    finally:
        unregister_suite(suite)
    dom = dump(page)
    assert_ran_nothing(dom)
    shown = parse(dom)
    assert shown.texts["pane-title"] == ["pibt", label]
    assert shown.texts["title"][0] == f"{suite} map 0, 3 agents"


# --- records an eval folder holds ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval")
    run_evaluation(EvalPlan(suite=SUITE, maps=1, agents=(4,), algos=("pibt", "random")), out, progress=False)
    return out


def rewritten(folder: Path, tmp_path: Path, change) -> Path:
    """A copy of `folder` whose first record is `change(record)` (a dict, or a list of records for that line)."""
    lines = (folder / "episodes.jsonl").read_text().splitlines()
    new = change(json.loads(lines[0]))
    records = new if isinstance(new, list) else [new]
    copy = tmp_path / "copy"
    copy.mkdir()
    (copy / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records) + "\n".join(lines[1:]) + "\n")
    return copy


BAD_FIELDS = [
    ("collision", "bogus", "not one of random_priority"),
    ("on_target", "<b>", "not one of finish, nothing"),
    ("max_steps", 0, "must be >= 1"),
    ("max_steps", 1e30, "not a finite int"),
    ("max_steps", 64.5, "not a finite int"),
    ("max_steps", "64", "not a finite int"),
    ("max_steps", True, "not a finite int"),
    ("max_steps", 2, "steps is more than its max_steps 2"),
    ("map", -1, "must be >= 0"),
    ("agents", 0, "must be >= 1"),
    ("seed", -4, "must be >= 0"),
    ("ISR", 1.5, "must be in 0..1"),
    ("steps", -1, "must be >= 0"),
    ("algo", None, "not a finite str"),
    ("suite", ["x" * 1000], "not a finite str"),
]


@pytest.mark.parametrize("key, value, message", BAD_FIELDS)
def test_a_broken_record_is_refused_in_one_line_by_view_and_by_eval_resume(
    folder, tmp_path, capsys, key, value, message
):
    copy = rewritten(folder, tmp_path, lambda r: {**r, key: value})
    assert cli.main(["view", str(copy), "--out", str(tmp_path / "v.html")]) == 2
    err = capsys.readouterr().err
    assert "episodes.jsonl:1: " in err and message in err and err.count("\n") == 1 and len(err) < 400, err
    assert not (tmp_path / "v.html").exists()
    plan = EvalPlan(suite=SUITE, maps=1, agents=(4,), algos=("pibt", "random"))
    with pytest.raises(EvaluationError, match=re.escape(message)):  # eval's resume: the same check
        run_evaluation(plan, copy, progress=False)


def test_a_missing_field_and_a_record_that_is_not_an_object_are_refused(folder, tmp_path, capsys):
    for change in (lambda r: {k: v for k, v in r.items() if k != "max_steps"}, lambda r: [[1, 2]]):
        copy = rewritten(folder, tmp_path, change)
        assert cli.main(["view", "--from", str(copy), "--out", str(tmp_path / "v.html")]) == 2
        err = capsys.readouterr().err
        assert "episodes.jsonl:1: not an episode record (missing" in err and err.count("\n") == 1, err
        shutil.rmtree(copy)


def test_a_repeated_record_is_refused_by_view_as_by_eval(folder, tmp_path, capsys):
    copy = rewritten(folder, tmp_path, lambda r: [r, {**r, "wall_time": 9.0}])
    assert cli.main(["view", str(copy), "--out", str(tmp_path / "v.html")]) == 2
    err = capsys.readouterr().err
    assert "episodes.jsonl:2: a second record of episode" in err and "first is on line 1" in err, err
    with pytest.raises(EvaluationError, match="episodes.jsonl:2: a second record of episode"):
        run_evaluation(EvalPlan(suite=SUITE, maps=1, agents=(4,), algos=("pibt", "random")), copy, progress=False)


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda r: {**r, "seed": r["seed"] + 1}, "is not one eval gives map 0 with 4 agents"),
        (lambda r: {**r, "SoC": r["SoC"] + 1}, "gives SoC"),
        (lambda r: {**r, "steps": r["steps"] - 1, "makespan": r["steps"] - 1}, "goes on past the record's"),
        (lambda r: {**r, "algo": "teleport"}, "episodes.jsonl:1: unknown algorithm"),
        (lambda r: {**r, "map": 500, "seed": 500_004}, "map 500 is out of range: suite 'labmaze-15x15' has"),
        (lambda r: {**r, "suite": "<nope>"}, "more than one episode: choose --suite ('<nope>', 'labmaze-15x15')"),
    ],
)
def test_a_record_that_does_not_replay_is_refused_in_one_line(folder, tmp_path, capsys, change, message):
    copy = rewritten(folder, tmp_path, change)
    chosen = ["--map", "500"] if "map 500" in message else []
    assert cli.main(["view", str(copy), *chosen, "--out", str(tmp_path / "v.html")]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err


# --- where the output goes -------------------------------------------------------------------------------


def unwritable_places(tmp_path: Path) -> list[tuple[Path, str]]:
    (tmp_path / "a-file").write_text("x")
    (tmp_path / "taken.html").mkdir()
    (tmp_path / "taken.png").mkdir()
    places = [
        (tmp_path / "taken.html", "is a folder"),
        (tmp_path / "a-file" / "deeper" / "x.html", "is not a folder"),
        (Path("/proc/mapf-hybrid-test/x.html"), "cannot write"),
    ]
    if os.geteuid() != 0:  # root writes anywhere a mode forbids
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        places.append((locked / "x.html", "cannot write there"))
    return places


def test_an_unwritable_out_is_one_line_for_view_and_render(tmp_path, capsys, monkeypatch):
    import hybrid.eval.viewer as viewer

    def no_play(*args, **kwargs):
        raise AssertionError("an episode was played before the output place was checked")

    for place, message in unwritable_places(tmp_path):
        if str(place).startswith("/proc"):
            monkeypatch.undo()  # /proc passes the early check (root); the write itself must fail in one line
        else:
            monkeypatch.setattr(viewer, "trace_episode", no_play)
        view = ["view", "--suite", SUITE, "--agents", "2", "--algos", "pibt", "--out", str(place)]
        for argv in (
            view,
            ["render", "--suite", SUITE, "--agents", "2", "--algo", "pibt", "--out", str(place.with_suffix(".png"))],
        ):
            assert cli.main(argv) == 2, argv
            err = capsys.readouterr().err
            assert message in err and err.count("\n") == 1 and "Traceback" not in err, err


def test_render_says_what_it_wrote(tmp_path, capsys):
    base = ["render", "--suite", SUITE, "--agents", "3", "--algo", "pibt", "--scale", "1", "--out"]
    written = {}
    for suffix in ("png", "gif", "svg"):
        assert cli.main([*base, str(tmp_path / f"r.{suffix}")]) == 0
        written[suffix] = capsys.readouterr().out
    steps = int(re.search(r"(\d+) steps;", written["png"]).group(1))
    assert written["png"].rstrip().endswith(f"(one frame, the last: step {steps})")
    assert written["gif"].rstrip().endswith(f"({steps + 1} frames, steps 0 to {steps})")
    assert f"{steps + 1} frames, steps 0 to {steps}" in written["svg"]


def test_view_reads_a_gzipped_log_as_kept_under_archive(folder, tmp_path, capsys):
    import gzip

    packed = tmp_path / "packed"
    packed.mkdir()
    (packed / "episodes.jsonl.gz").write_bytes(gzip.compress((folder / "episodes.jsonl").read_bytes()))
    assert cli.main(["view", str(packed), "--out", str(tmp_path / "v.html")]) == 0
    assert "pibt: CSR" in capsys.readouterr().out
