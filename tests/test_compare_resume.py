"""The study's plan, resume/skip logic and bad input, with a fake runner (no training)."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path
from typing import Any

import pytest

from experiments.study import RESULT, StudyError, Unit, is_done, load_preset, plan, run_study
from swarmcli.main import main


class FakeRunner:
    """A study backend that 'trains' and 'evaluates' instantly; fails the keys in ``fail``."""

    def __init__(self, fail: tuple[str, ...] = ()) -> None:
        self.fail = set(fail)
        self.queue: dict[int, dict[str, Any]] = {}
        self.ran: list[str] = []
        self.inputs: dict[str, dict[str, bytes]] = {}
        self.submitted = 0

    def submit(self, unit: dict[str, Any], inputs: dict[str, bytes]) -> int:
        self.submitted += 1
        h = self.submitted
        self.queue[h] = unit
        self.inputs[Unit.from_dict(unit).key] = inputs
        return h

    def wait_one(self, handles: list[Any]) -> tuple[Any, Any]:
        h = handles[-1]
        unit = self.queue.pop(h)
        key = Unit.from_dict(unit).key
        self.ran.append(key)
        if key in self.fail:
            return h, RuntimeError(f"boom in {key}\nsecond line")
        files = {RESULT: json.dumps({"unit": unit, "key": key}).encode()}
        if unit["kind"] == "train":
            files |= {"policy.onnx": b"onnx", "policy.onnx.json": b"{}"}
        return h, files

    def close(self) -> None:
        pass


def test_shipped_presets_expand_into_the_study() -> None:
    tiny = plan(load_preset("tiny"))
    # 2 algorithms x (3 P2D cells + 1 Course3D cell) + their 4 trainings + the scripted baseline's 4 cells
    assert len(tiny) == 16 and sum(u.kind == "train" for u in tiny) == 4
    assert sum(u.algo == "scripted" for u in tiny) == 4
    paper = load_preset("paper")
    assert paper.seeds == 6 and paper.algos == ("ddpg", "sac", "ppo", "trpo", "maddpg")
    assert paper.baselines == ("scripted",) and paper.p2d is not None and paper.p2d.train_worlds == "procedural"
    units = plan(paper)
    evals = [u for u in units if u.kind == "eval" and u.algo != "scripted"]
    scripted = [u for u in units if u.algo == "scripted"]
    trains = {u.key: u for u in units if u.kind == "train"}
    # P2D: maps 1-10 with 6 UAVs plus map 1 with 10 and 20 = 12 (map, size) pairs; Course3D one cell
    assert len(evals) == (12 + 1) * 5 * 6 and len(scripted) == (12 + 1) * 6
    # procedural worlds: one P2D training per algorithm (MADDPG's pooled critic too), one Course3D each
    assert len(trains) == (5 + 5) * 6
    assert len({u.key for u in units}) == len(units)
    assert all(u.depends in trains for u in evals)
    assert all(u.kind == "eval" and not u.depends and not u.policy_file for u in scripted)
    assert {(u.env, u.map, u.size, u.seed) for u in scripted} == {(u.env, u.map, u.size, u.seed) for u in evals}
    assert {(u.map, u.size) for u in evals if u.env == "p2d"} == {(m, 6) for m in range(1, 11)} | {(1, 10), (1, 20)}
    # P2D policies train on procedural worlds (no scenario); every eval records the training behind its policy
    p2d_trains = [u for u in trains.values() if u.env == "p2d"]
    assert all(u.scenario == "" and u.options["env"]["worlds"] == "procedural" for u in p2d_trains)
    sizes = sorted(u.options["env"].get("swarm_sizes", [0])[0] for u in p2d_trains if u.seed == 0)
    assert sizes == [0, 0, 0, 0, 0]
    keys = {u.key for u in p2d_trains if u.seed == 0}
    assert {"train/p2d/ddpg/procedural/seed0", "train/p2d/maddpg/procedural/seed0"} <= keys
    assert len({u.options["policy"] for u in evals}) == len(trains)
    quick = load_preset("quick")
    assert quick.p2d is not None and quick.p2d.train_worlds == "procedural" and quick.seeds == 2
    assert len(plan(quick.with_seeds(1))) == len(plan(quick)) // 2
    # the tiny preset keeps training on map 1 (fast); train_worlds = "scenario" is the default
    t = load_preset("tiny")
    assert t.p2d is not None and t.p2d.train_worlds == "scenario"


def test_a_rerun_skips_finished_units(tmp_path: Path) -> None:
    units = plan(load_preset("tiny").with_seeds(2))
    r1 = FakeRunner()
    s1 = run_study(units, tmp_path, runner=r1, progress=False)
    assert (s1.ran, s1.skipped, s1.failed) == (len(units), 0, {})
    # training ran before the evaluations that fly its policy, which got its files
    for u in units:
        if u.depends:
            assert r1.ran.index(u.depends) < r1.ran.index(u.key)
            assert r1.inputs[u.key] == {"policy.onnx": b"onnx", "policy.onnx.json": b"{}"}
    assert all(is_done(tmp_path, u) for u in units)

    r2 = FakeRunner()
    s2 = run_study(units, tmp_path, runner=r2, progress=False)
    assert (s2.ran, s2.skipped, r2.ran) == (0, len(units), [])

    # a lost result reruns that cell alone; a half-written one (no result.json yet) too
    cell = next(u for u in units if u.kind == "eval")
    (tmp_path / cell.key / RESULT).unlink()
    r3 = FakeRunner()
    assert run_study(units, tmp_path, runner=r3, progress=False).ran == 1 and r3.ran == [cell.key]


def test_changed_settings_rerun_only_the_affected_cells(tmp_path: Path) -> None:
    preset = load_preset("tiny")
    units = plan(preset)
    run_study(units, tmp_path, runner=FakeRunner(), progress=False)
    assert preset.p2d is not None
    more = dataclasses.replace(preset, p2d=dataclasses.replace(preset.p2d, train_steps={"ddpg": 999, "ppo": 200}))
    units2 = plan(more)
    r = FakeRunner()
    run_study(units2, tmp_path, runner=r, progress=False)
    # the DDPG P2D training and the three cells that fly its policy; nothing else
    assert sorted(r.ran) == sorted(
        ["train/p2d/ddpg/map01_n6/seed0"] + [f"cells/p2d/map01/n{n}/ddpg/seed0" for n in (6, 10, 20)]
    )


def test_a_failed_unit_skips_its_cells_and_is_retried(tmp_path: Path) -> None:
    units = plan(load_preset("tiny"))
    bad = "train/p2d/ppo/map01_n6/seed0"
    s = run_study(units, tmp_path, runner=FakeRunner(fail=(bad,)), progress=False)
    assert s.failed[bad] == "RuntimeError: second line"
    assert (tmp_path / bad / "error.txt").read_text().startswith("RuntimeError")
    skipped = {k for k, v in s.failed.items() if v.startswith("skipped")}
    assert skipped == {f"cells/p2d/map01/n{n}/ppo/seed0" for n in (6, 10, 20)}
    r = FakeRunner()
    s2 = run_study(units, tmp_path, runner=r, progress=False)
    assert s2.failed == {} and sorted(r.ran) == sorted([bad, *skipped])
    assert not (tmp_path / bad / "error.txt").exists()


def _one_line_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    capsys.readouterr()
    try:
        code = main(argv)
    except SystemExit as exc:
        code = int(exc.code or 0)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    return err[0]


def test_reuse_needs_shipped_policies(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = ["--out", str(tmp_path / "study"), "--quiet"]
    err = _one_line_exit_2(["compare", "--preset", "tiny", "--reuse", str(tmp_path / "none"), *out], capsys)
    assert "--reuse: no shipped policies in" in err and "p2d/ddpg.onnx" in err
    ship = tmp_path / "shipped"
    (ship / "p2d").mkdir(parents=True)
    for name in ("ddpg.onnx", "ddpg.onnx.json"):
        (ship / "p2d" / name).write_bytes(b"x")
    err = _one_line_exit_2(["compare", "--preset", "tiny", "--reuse", str(ship), *out], capsys)
    assert "3 shipped policies missing" in err and "course3d/ddpg" in err
    for env, algo in (("p2d", "ppo"), ("course3d", "ddpg"), ("course3d", "ppo")):
        (ship / env).mkdir(exist_ok=True)
        (ship / env / f"{algo}.onnx").write_bytes(b"x")
    units = plan(load_preset("tiny"), reuse=ship)
    assert all(u.kind == "eval" and not u.depends for u in units)
    assert all(Path(u.policy_file).is_file() for u in units if u.algo != "scripted")
    assert sum(u.algo == "scripted" for u in units) == 4
    (ship / "p2d" / "ppo_n20.onnx").write_bytes(b"y")  # a size-specific policy wins
    n20 = [u for u in plan(load_preset("tiny"), reuse=ship) if u.algo == "ppo" and u.size == 20]
    assert n20[0].policy_file.endswith("ppo_n20.onnx")


def test_bad_presets_and_arguments(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('algos = ["ddpg"]\n[p2d]\nmaps = [1]\nepisodez = 2\n[p2d.train_steps]\ndefault = 10\n')
    with pytest.raises(StudyError, match=r"bad.toml: p2d.episodez: unknown key"):
        load_preset(str(bad))
    bad.write_text('algos = ["a2c"]\n')
    with pytest.raises(StudyError, match=r"algos: expected a non-empty list"):
        load_preset(str(bad))
    bad.write_text('algos = ["ddpg"]\n[p2d]\nmaps = [1]\n')
    with pytest.raises(StudyError, match=r"p2d.train_steps.ddpg: expected a positive integer"):
        load_preset(str(bad))
    bad.write_text('algos = ["ddpg"]\n[p2d]\nmaps = [12]\n[p2d.train_steps]\ndefault = 10\n')
    with pytest.raises(StudyError, match=r"p2d.maps: the paper's maps are 1..10"):
        load_preset(str(bad))
    for text, key in (
        ('baselines = ["bar"]\n', r"baselines: expected a list of: scripted"),
        ('baselines = "scripted"\n', r"baselines: expected a list, got 'scripted'"),
        (
            '[p2d]\nmaps = [1]\ntrain_worlds = "foo"\n[p2d.train_steps]\ndefault = 10\n',
            r"p2d.train_worlds: expected one of",
        ),
    ):
        bad.write_text('algos = ["ddpg"]\n' + text)
        with pytest.raises(StudyError, match=rf"^{re.escape(str(bad))}: {key}") as info:
            load_preset(str(bad))
        assert "\n" not in str(info.value)
        err = _one_line_exit_2(["compare", "--preset", str(bad), "--out", str(tmp_path / "s")], capsys)
        assert str(bad) in err and key.split(":")[0] in err
    out = ["--out", str(tmp_path / "study")]
    assert "no such preset file" in _one_line_exit_2(["compare", "--preset", "nope", *out], capsys)
    assert "--seeds: expected a positive integer" in _one_line_exit_2(["compare", "--seeds", "0", *out], capsys)
    assert "--workers" in _one_line_exit_2(["compare", "--workers", "-1", *out], capsys)
    assert "invalid int value" in _one_line_exit_2(["compare", "--seeds", "two", *out], capsys)


def test_resume_does_not_fly_finished_scripted_cells_again(tmp_path: Path) -> None:
    units = plan(load_preset("tiny"))
    scripted = [u for u in units if u.algo == "scripted"]
    assert {u.key for u in scripted} == {f"cells/p2d/map01/n{n}/scripted/seed0" for n in (6, 10, 20)} | {
        "cells/course3d/course/n2/scripted/seed0"
    }
    r1 = FakeRunner()
    run_study(units, tmp_path, runner=r1, progress=False)
    assert all(r1.inputs[u.key] == {} for u in scripted)  # no policy to send: flown by name
    r2 = FakeRunner()
    assert run_study(units, tmp_path, runner=r2, progress=False).ran == 0 and r2.ran == []
    # a lost scripted result reruns that cell alone; retraining an algorithm leaves the baseline alone
    (tmp_path / scripted[0].key / RESULT).unlink()
    r3 = FakeRunner()
    run_study(units, tmp_path, runner=r3, progress=False)
    assert r3.ran == [scripted[0].key]
    preset = load_preset("tiny")
    assert preset.p2d is not None
    more = dataclasses.replace(preset, p2d=dataclasses.replace(preset.p2d, train_steps={"ddpg": 999, "ppo": 999}))
    r4 = FakeRunner()
    run_study(plan(more), tmp_path, runner=r4, progress=False)
    assert r4.ran and not any("scripted" in k for k in r4.ran)
    # baselines = [] leaves them out
    assert not any(u.algo == "scripted" for u in plan(dataclasses.replace(preset, baselines=())))
