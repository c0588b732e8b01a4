"""scripts/p2d_heldout.py at its smallest: two policies on one map pair, the merged table, the bars, the page."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_heldout_script_merges_the_parts_and_judges_the_bars(tmp_path: Path) -> None:
    out, page = tmp_path / "run", tmp_path / "page.md"
    cmd = [sys.executable, "scripts/p2d_heldout.py", "--policy", "policies/shipped/p2d/ppo.onnx", "--policy",
           "scripted", "--episodes", "1", "--maps", "1", "--no-n20", "--jobs", "2", "--out", str(out),
           "--write", str(page)]  # fmt: skip
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-800:]
    table = json.loads((out / "n6" / "table.json").read_text())
    assert [(c["policy"], c["scenario"]) for c in table["cells"]] == [
        ("ppo", "map01_n6"), ("ppo", "held01_n6"), ("scripted", "map01_n6"), ("scripted", "held01_n6")
    ]
    # the bars judge the learned policy only, on the merged table's means
    mean = table["means"]["ppo"]
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith(("PASS", "FAIL"))]
    assert any(ln.endswith(f"each.at_target [ppo]: {mean['at_target']:.3f} (bar >= 0.8)") for ln in lines), lines
    assert not any("[scripted]" in ln for ln in lines)
    text = page.read_text()
    assert "swarm evaluate --policy policies/shipped/p2d/ppo.onnx --policy scripted" in text
    assert "**UAVs at target**" in text and "| scripted |" in text and "each.collision [ppo]" in text

    # --reuse: both parts' arguments, policy files and code are unchanged, so nothing is flown again
    again = subprocess.run([*cmd, "--reuse"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-800:]
    assert again.stdout.count("reused ") == 2 and "$ swarm evaluate" not in again.stdout
    assert json.loads((out / "n6" / "table.json").read_text()) == table
    # another episode count is another key: flown again
    more = subprocess.run([*cmd[:-2], "--episodes", "2", "--reuse"], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)  # fmt: skip
    assert more.returncode == 0 and more.stdout.count("$ swarm evaluate") == 2 and "reused " not in more.stdout


@pytest.mark.parametrize("bad", [["--episodes", "0"], ["--maps", "11"]])
def test_heldout_script_refuses_bad_arguments_in_one_line(bad: list[str]) -> None:
    res = subprocess.run([sys.executable, "scripts/p2d_heldout.py", "--policy", "scripted", *bad], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)  # fmt: skip
    assert res.returncode == 2 and "Traceback" not in res.stderr and bad[0] in res.stderr
