"""swarm evaluate end to end (P2D, Course3D, the scripted pilot) and its bad input: one line, exit 2."""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from swarmcli.main import main

ROOT = Path(__file__).resolve().parents[1]
MAP1 = ROOT / "scenarios" / "p2d" / "map01_n6.toml"
COURSE = ROOT / "scenarios" / "course3d.toml"


def _spec(env: str) -> dict[str, Any]:
    if env == "p2d":
        from flightsim.envs.p2d import P2DParallelEnv

        spec = P2DParallelEnv(MAP1).spec
    else:
        from flightsim.envs.course3d import Course3DCore

        spec = Course3DCore(COURSE, count=1).spec
    d = dataclasses.asdict(spec)
    d["obs_names"], d["act_names"] = list(spec.obs_names), list(spec.act_names)
    return d


def make_policy(path: Path, env: str, obs_dim: int | None = None, sidecar: bool = True) -> Path:
    """A randomly initialised linear policy exported to ONNX with a sidecar for ``env``'s spec
    (``obs_dim`` overrides the spec's, for a mismatched policy)."""
    import torch

    from deploy.onnx_policy import POLICY_FORMAT
    from policies.export import export_onnx

    spec = _spec(env)
    if obs_dim is not None:
        spec.update(obs_dim=obs_dim, obs_names=[f"x{i}" for i in range(obs_dim)])
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(spec["obs_dim"], spec["act_dim"]), torch.nn.Tanh())
    path.parent.mkdir(parents=True, exist_ok=True)
    export_onnx(net, spec["obs_dim"], path)
    if sidecar:
        meta = {
            "format": POLICY_FORMAT,
            "spec": spec,
            "env": env,
            "algo": "random",
            "onnx_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
        }
        path.with_name(path.name + ".json").write_text(json.dumps(meta))
    return path


@pytest.fixture(scope="module")
def p2d_policy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_policy(tmp_path_factory.mktemp("pol") / "p2d.onnx", "p2d")


def test_evaluate_p2d_writes_metrics_trajectories_and_plots(
    p2d_policy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    argv = ["evaluate", "--policy", str(p2d_policy), "--scenario", str(MAP1), "--episodes", "2", "--seed", "5"]
    assert main([*argv, "--max-time", "40", "--out", str(out), "--quiet"]) == 0
    assert f"report: {out / 'report.md'}" in capsys.readouterr().out
    for name in ("metrics.json", "metrics.csv", "trajectories.npz", "episode0.png", "episode1.png", "report.md"):
        assert (out / name).stat().st_size > 0, name
    m = json.loads((out / "metrics.json").read_text())
    assert m["env"] == "p2d" and m["uavs"] == 6 and [e["seed"] for e in m["episodes"]] == [5, 6]
    assert set(m["summary"]["tdc_m"]) == {"n", "mean", "std", "ci95_low", "ci95_high"}
    tr = np.load(out / "trajectories.npz")
    refs = m["reference_lengths_m"]
    assert len(refs) == 6 and min(refs) > 10.0
    for k, ep in enumerate(m["episodes"]):
        pos, n = tr[f"ep{k}_pos_m"], tr[f"ep{k}_samples"]
        assert pos.shape[0] <= 41 and pos.shape[1:] == (6, 2)
        for i, u in enumerate(ep["metrics"]["uavs"]):
            flown = np.linalg.norm(np.diff(pos[: n[i], i], axis=0), axis=1).sum()
            assert u["tdc_m"] == pytest.approx(flown, rel=1e-5)
            assert u["path_over_reference"] == pytest.approx(u["tdc_m"] / refs[i])
            assert u["completion_mark"] in ("X", "∞") or float(u["completion_mark"]) > 0
    assert "reference_0" in tr and tr["reference_0"].shape[1] == 2
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert len(rows) == 12 and rows[0]["outcome"] in ("done", "crashed", "timeout")


def test_evaluate_scripted_pilot_on_course3d(tmp_path: Path) -> None:
    out = tmp_path / "run"
    argv = ["evaluate", "--policy", "scripted", "--scenario", str(COURSE), "--count", "2", "--max-time", "6"]
    assert main([*argv, "--out", str(out), "--quiet"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["env"] == "course3d" and m["policy"] == "scripted" and m["uavs"] == 2
    u = m["episodes"][0]["metrics"]["uavs"][0]
    # 6 s at ~22 m/s, still on the first leg: out of time, flown 120-150 m, rays recorded for the OHP
    assert u["outcome"] == "timeout" and u["completion_mark"] == "∞"
    assert 110 < u["tdc_m"] < 150 and u["ohp"] is not None
    # flown through Course3D like a policy, so it has the env's return: ~0.005 per metre gained towards
    # checkpoint 1 (130 m) less the time penalty
    assert 0.4 < m["episodes"][0]["values"]["return"] < 0.8
    assert (out / "episode0.png").stat().st_size > 0


def test_evaluate_scripted_pilot_on_p2d(tmp_path: Path) -> None:
    out = tmp_path / "run"
    argv = ["evaluate", "--policy", "scripted", "--scenario", str(MAP1), "--count", "3", "--seed", "4"]
    assert main([*argv, "--out", str(out), "--quiet"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["env"] == "p2d" and m["policy"] == "scripted" and m["uavs"] == 3
    uavs = m["episodes"][0]["metrics"]["uavs"]
    assert all(u["outcome"] == "done" for u in uavs)  # the A* pilot arrives, and near the A* length
    assert all(0.9 < u["path_over_reference"] < 1.3 for u in uavs)
    assert m["episodes"][0]["values"]["return"] > 10.0  # the environment's reward, as for a policy
    assert (out / "episode0.png").stat().st_size > 0


def test_evaluate_with_scenario_overrides_flies_and_records_them(tmp_path: Path) -> None:
    out = tmp_path / "run"
    argv = ["evaluate", "--policy", "scripted", "--scenario", str(COURSE), "--max-time", "2", "--quiet"]
    sets = ["--scenario-set", "fleet.count=2", "--scenario-set", "wind.turbulence_severity=4"]
    assert main([*argv, *sets, "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["uavs"] == 2  # the override changed what was flown
    assert m["scenario_overrides"] == ["fleet.count=2", "wind.turbulence_severity=4"]
    head = (out / "scenario.toml").read_text().splitlines()[:2]
    assert head == [f"# flown with the override {o} (swarm evaluate --scenario-set)" for o in m["scenario_overrides"]]


def test_evaluate_table_of_policies_by_scenarios(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    held = ROOT / "scenarios" / "p2d" / "heldout" / "held01_n6.toml"
    pol = make_policy(tmp_path / "lin.onnx", "p2d")
    out = tmp_path / "t"
    argv = ["evaluate", "--policy", "scripted", "--policy", str(pol), "--scenario", str(MAP1), "--scenario", str(held)]
    assert main([*argv, "--episodes", "2", "--max-time", "150", "--out", str(out), "--quiet"]) == 0
    doc = json.loads((out / "table.json").read_text())
    cells = {(c["policy"], c["scenario"]): c for c in doc["cells"]}
    # cells are named by the sidecar's algorithm ("random" for make_policy's)
    assert set(cells) == {(p, s) for p in ("scripted", "random") for s in ("map01_n6", "held01_n6")}
    for (p, s), c in cells.items():
        # each cell pools its sub-folder's 2 episodes x 6 UAVs
        rows = list(csv.DictReader((out / f"{p}__{s}" / "metrics.csv").read_text().splitlines()))
        assert len(rows) == 12 and c["episodes"] == 2 and c["uavs"] == 6
        assert c["at_target"] == pytest.approx(sum(r["outcome"] == "done" for r in rows) / 12)
        assert c["collision_rate"] == pytest.approx(sum(r["outcome"] == "crashed" for r in rows) / 12)
        done = [float(r["path_over_reference"]) for r in rows if r["outcome"] == "done"]
        # the CSV keeps 4 decimals
        assert c["path_over_astar"] == (pytest.approx(sum(done) / len(done), abs=1e-3) if done else None)
    # the A* pilot reaches its goals on both maps within 150 s; a random linear policy does not
    assert cells[("scripted", "map01_n6")]["at_target"] >= 5 / 6
    assert cells[("scripted", "held01_n6")]["at_target"] >= 5 / 6
    assert doc["means"]["random"]["at_target"] < 0.5
    md = (out / "table.md").read_text()
    assert "| scripted |" in md and "map01_n6" in md and "held01_n6" in md and "table:" in capsys.readouterr().out


def test_evaluate_course3d_policy_takes_the_env_from_the_sidecar(tmp_path: Path) -> None:
    pol = make_policy(tmp_path / "c3d.onnx", "course3d")
    out = tmp_path / "run"
    argv = ["evaluate", "--policy", str(pol), "--scenario", str(COURSE), "--count", "2", "--max-time", "2"]
    assert main([*argv, "--out", str(out), "--quiet"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["env"] == "course3d" and m["policy_meta"]["algo"] == "random"
    assert m["episodes"][0]["values"]["return"] is not None


def _bad_cases(tmp: Path, p2d_policy: Path) -> list[tuple[list[str], str]]:
    wrong = make_policy(tmp / "wrong.onnx", "p2d", obs_dim=10)
    lonely = make_policy(tmp / "lonely.onnx", "p2d", sidecar=False)
    base = ["evaluate", "--scenario", str(MAP1)]
    return [
        ([*base, "--policy", str(tmp / "nope.onnx")], "--policy: policy file not found"),
        ([*base, "--policy", str(wrong)], "obs_dim 10 (environment: 85)"),
        ([*base, "--policy", str(lonely)], "sidecar lonely.onnx.json is missing"),
        ([*base, "--policy", str(p2d_policy), "--episodes", "0"], "--episodes: expected a positive integer, got 0"),
        ([*base, "--policy", str(p2d_policy), "--episodes", "-3"], "--episodes: expected a positive integer, got -3"),
        ([*base, "--policy", str(p2d_policy), "--episodes", "x"], "argument --episodes: invalid int value"),
        ([*base, "--policy", str(p2d_policy), "--count", "9"], "--count: expected 1..6"),
        (["evaluate", "--policy", str(p2d_policy), "--scenario", str(COURSE)], "is 3D but a p2d policy needs a 2D"),
        (["evaluate", "--policy", "scripted", "--scenario", str(MAP1), "--count", "7"], "--count: expected 1..6"),
        (["evaluate", "--policy", str(p2d_policy), "--scenario", str(tmp / "none.toml")], "none.toml: no such file"),
        ([*base, "--policy", "scripted", "--scenario-set", "wind.turbulence_severty=4"],
         "wind.turbulence_severty: unknown key"),
        ([*base, "--policy", "scripted", "--scenario-set", "fleet.count"], "override 'fleet.count': expected KEY"),
        ([*base, "--policy", "scripted", "--scenario-set", "fleet.count=seven"], "map01_n6.toml: fleet.count: "),
    ]  # fmt: skip


def test_evaluate_bad_input_is_one_line_exit_2(
    p2d_policy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for argv, text in _bad_cases(tmp_path, p2d_policy):
        capsys.readouterr()
        try:
            code = main([*argv, "--out", str(tmp_path / "out")])  # progress on: still one line
        except SystemExit as exc:  # argparse's own errors
            code = int(exc.code or 0)
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2, (argv, err)
        assert len(err) == 1 and text in err[0], (text, err)
    assert not (tmp_path / "out").exists()  # refused before anything was written
