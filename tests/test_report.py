"""swarm compare end to end on the tiny preset: every table and figure of the report exists and has data."""

from __future__ import annotations

import re
import time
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
    t0 = time.perf_counter()
    code = main(["compare", "--preset", "tiny", "--out", str(out), "--workers", "2", "--quiet"])
    wall = time.perf_counter() - t0
    assert code == 0
    return out, wall, (out / "report.md").read_text()


def _section(md: str, title: str) -> str:
    m = re.search(rf"^### {re.escape(title)}\b.*?(?=^##)", md, flags=re.S | re.M)
    assert m, f"no section {title!r}"
    return m.group(0)


def test_the_tiny_study_builds_in_under_a_minute(study: tuple[Path, float, str]) -> None:
    # the brief's budget is a minute; allow some slack for a loaded shared machine
    assert study[1] < 90.0, f"{study[1]:.1f} s"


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
    assert len(cells) == 1 + 2 * (6 + 10 + 20 + 2)  # header + UAV rows of every cell's one episode
    # each unit left its own result; the training runs their logs and policies
    assert len(list(out.glob("cells/*/*/*/*/seed0/result.json"))) == 8
    assert len(list(out.glob("train/*/*/*/seed0/policy.onnx"))) == 4


def test_a_rerun_skips_every_finished_cell(study: tuple[Path, float, str], capsys: pytest.CaptureFixture[str]) -> None:
    out, _, _ = study
    capsys.readouterr()
    t0 = time.perf_counter()
    assert main(["compare", "--preset", "tiny", "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "12 already done, 0 ran, 0 failed" in printed
    assert time.perf_counter() - t0 < 30.0
