"""swarm compare end to end on the tiny preset: every table and figure of the report exists and has data."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from swarmcli.main import main

TABLES = ("Table 4", "Table A3", "Table A4", "Table A5", "Table A6", "Table A7", "Table 5", "Table 6", "Table A1")
TABLES += ("Table A2", "Table 7")
FIGURES = ("fig6_p2d_trajectories", "fig7_p2d_maps", "fig8_course3d_top", "fig9_course3d_side", "training_curves")


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, float, str]:
    """2 algorithms x map 1 (6, 10, 20 UAVs) + Course3D x 1 seed, a few hundred training steps, 2 worker processes."""
    out = tmp_path_factory.mktemp("study") / "tiny"
    code = main(["compare", "--preset", "tiny", "--out", str(out), "--workers", "2", "--quiet"])
    assert code == 0
    return out, 0.0, (out / "report.md").read_text()


def _section(md: str, title: str) -> str:
    m = re.search(rf"^### {re.escape(title)}\b.*?(?=^##)", md, flags=re.S | re.M)
    assert m, f"no section {title!r}"
    return m.group(0)


def test_the_tiny_study_stays_a_smoke_test() -> None:
    """Its budget (about a minute on an idle 2-core machine) held as work, not as a wall-clock
    deadline, which a busy machine misses: a few hundred training steps, one episode per cell, short
    episodes, 2 UAVs on Course3D."""
    from experiments.study.schema import load_preset

    p = load_preset("tiny")
    assert p.seeds == 1 and len(p.algos) <= 2 and p.train_eval_episodes == 1
    assert p.p2d is not None and p.course3d is not None
    assert max(p.p2d.train_steps.values()) <= 300 and max(p.course3d.train_steps.values()) <= 150
    assert p.p2d.episodes == p.course3d.episodes == 1 and (p.p2d.max_steps or 10**9) <= 100
    assert (p.course3d.episode_limit_s or 1e9) <= 20.0 and (p.course3d.train_episode_limit_s or 1e9) <= 15.0
    assert p.course3d.count is not None and p.course3d.count <= 2


def test_every_table_exists_with_ours_beside_the_papers(study: tuple[Path, float, str]) -> None:
    _, _, md = study
    for title in TABLES:
        sec = _section(md, title)
        rows = [r for r in sec.splitlines() if r.startswith("| ") and not r.startswith("| UAV |")]
        body = [r for r in rows[1:] if not set(r) <= set("|-")]
        assert len(body) >= 1, title
        # every data cell reads 'ours (paper)'; ours is a number or a mark except where no UAV got
        # that far (the tiny study's 15 s Course3D episodes reach no checkpoint: Tables A1, A2)
        assert all("(" in r for r in body), title
        if title not in ("Table A1", "Table A2"):
            assert re.search(r"\| (-?[\d.]+|X|∞)[ (±]", sec), title
    t4 = _section(md, "Table 4")
    assert "(97 ± 2.3)" in t4 and "∼15%" in t4  # the paper's DDPG UAV 1 time and OHP
    assert "(1241.34 ± 32.51)" in _section(md, "Table 5")
    assert "(206571)" in _section(md, "Table 7")


def test_every_figure_exists_and_is_a_png(study: tuple[Path, float, str]) -> None:
    out, _, md = study
    for name in FIGURES:
        f = out / "figures" / f"{name}.png"
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f.stat().st_size > 10_000, name
        assert f"figures/{name}.png" in md


def test_summary_statistics_and_raw_data(study: tuple[Path, float, str]) -> None:
    out, _, md = study
    summary = md.split("## Summary", 1)[1].split("\n## ", 1)[0]
    assert summary.count("\n- **") >= 8 and "leads" in summary
    stats = md.split("## Statistics over seeds", 1)[1]
    assert "95% CI (t)" in stats and "| DDPG | tdc_m | 1 |" in stats
    for name in ("cells.csv", "summary.csv", "training.csv", "results.json"):
        assert (out / "raw" / name).stat().st_size > 100, name
    cells = (out / "raw" / "cells.csv").read_text().splitlines()
    # header + UAV rows of every cell's one episode: 2 algorithms and the scripted baseline
    assert len(cells) == 1 + 3 * (6 + 10 + 20 + 2)
    # each unit left its own result; the training runs their logs and policies
    assert len(list(out.glob("cells/*/*/*/*/seed0/result.json"))) == 12
    assert len(list(out.glob("train/*/*/*/seed0/policy.onnx"))) == 4


def test_a_rerun_skips_every_finished_cell(study: tuple[Path, float, str], capsys: pytest.CaptureFixture[str]) -> None:
    out, _, _ = study
    capsys.readouterr()
    assert main(["compare", "--preset", "tiny", "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "16 already done, 0 ran, 0 failed" in printed  # nothing trained or flown again


def _row(sec: str, label: str) -> list[str]:
    """The cells of the table row starting with ``| label |``."""
    rows = [r for r in sec.splitlines() if r.startswith(f"| {label} |")]
    assert len(rows) == 1, (label, rows)
    return [c.strip() for c in rows[0].strip("|").split("|")]


def _header(sec: str) -> list[str]:
    return [c.strip() for c in next(r for r in sec.splitlines() if r.startswith("| ")).strip("|").split("|")]


def test_the_scripted_baseline_is_a_column_with_the_direct_evaluations_values(study: tuple[Path, float, str]) -> None:
    from experiments.evaluation import evaluate
    from experiments.study import EVAL_SEED_BASE, load_preset

    out, _, md = study
    for title in ("Table 4", "Table A3", "Table A4", "Table A5", "Table A6", "Table A7"):
        assert _header(_section(md, title))[-1] == "scripted (A*)", title
    for title in ("Table 5", "Table 6"):
        assert _row(_section(md, title), "scripted (rays)")[1:], title
    # the cells equal evaluate(..., "scripted", ...) of the same scenario, episodes and seeds
    tiny = load_preset("tiny")
    assert tiny.p2d is not None and tiny.course3d is not None
    p2d = evaluate("p2d", tiny.p2d.scenario(1, 6), "scripted", tiny.p2d.episodes, EVAL_SEED_BASE,
                   max_steps=tiny.p2d.max_steps).summary()  # fmt: skip
    a5 = _row(_section(md, "Table A5"), "Map 1")
    assert a5[-1] == f"{p2d['dtg_m'].mean:.3f} (–)"
    assert _row(_section(md, "Table A6"), "Map 1")[-1] == f"{p2d['tdc_m'].mean:.2f} (–)"
    assert _row(_section(md, "Table 4"), "OHP")[-1] == f"{p2d['ohp'].mean:.3f} (–)"
    c = tiny.course3d
    c3d = evaluate("course3d", c.scenario, "scripted", c.episodes, EVAL_SEED_BASE, count=c.count,
                   episode_limit_s=c.episode_limit_s).summary()  # fmt: skip
    t6 = _row(_section(md, "Table 6"), "scripted (rays)")
    assert t6[1:] == [f"{c3d['tdc_m'].mean:.1f} (–)", f"{c3d['dtg_m'].mean:.1f} (–)", f"{c3d['av_m_s'].mean:.2f} (–)"]
    doc = json.loads((out / "cells/course3d/course/n2/scripted/seed0/result.json").read_text())
    assert doc["metrics"]["summary"]["tdc_m"]["mean"] == pytest.approx(c3d["tdc_m"].mean)
    # Table 7 (training) has no baseline row; the statistics summarise it like an algorithm
    assert "scripted" not in _section(md, "Table 7")
    assert "| scripted (A*) | tdc_m | 1 |" in md and "| scripted (rays) | tdc_m | 1 |" in md
    # the figures drawn per algorithm have it too (legends are in the PNGs; the data in the trajectories)
    assert (out / "cells/p2d/map01/n6/scripted/seed0/trajectories.npz").stat().st_size > 0


def test_the_baseline_is_left_out_of_the_rankings_against_the_paper(study: tuple[Path, float, str]) -> None:
    from experiments.report import StudyData, rankings
    from experiments.report.tables import Ranking
    from experiments.study import load_preset, plan

    out, _, md = study
    tiny = load_preset("tiny")
    ranks = rankings(StudyData(out, tiny, plan(tiny)))
    assert ranks and all(set(r.ours) == {"ddpg", "ppo"} and "scripted" not in r.paper for r in ranks)
    assert all(set(r.baselines) <= {"scripted (A*)", "scripted (rays)"} and r.baselines for r in ranks)
    summary = md.split("## Summary", 1)[1].split("\n## ", 1)[0]
    assert "left out of Kendall tau" in summary
    for line in summary.splitlines():
        if line.startswith("- **"):
            ranked = line.split("Baseline (not ranked)")[0]
            assert "SCRIPTED" not in ranked.upper(), line
    # by hand: the baseline changes neither the order nor tau, and is placed among ours
    r = Ranking("x", True, {"ddpg": 2.0, "ppo": 1.0}, {"ddpg": 5.0, "ppo": 3.0}, {"scripted (A*)": 1.5})
    plain = Ranking("x", True, {"ddpg": 2.0, "ppo": 1.0}, {"ddpg": 5.0, "ppo": 3.0})
    assert r.line().startswith(plain.line()) and "Kendall tau +1.00" in plain.line()
    assert r.line().endswith(" Baseline (not ranked): scripted (A*) 1.5, would place 2 of 3.")


def test_the_report_says_where_the_policies_trained(study: tuple[Path, float, str]) -> None:
    out, _, md = study
    assert "- P2D: DDPG, PPO on map 1 (map01_n6.toml, 6 UAVs)" in md
    assert "- Course3D: DDPG, PPO on course3d.toml (2 UAVs)" in md
    raw = json.loads((out / "raw" / "results.json").read_text())
    where = ["map 1 (map01_n6.toml, 6 UAVs)"]
    assert raw["trained_on"]["p2d"] == {"ddpg": where, "ppo": where}
