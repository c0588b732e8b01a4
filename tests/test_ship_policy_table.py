"""scripts/ship_policy.py --table: the shipped README from hand-built records, curves and held-out page."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _record(env: str, algo: str) -> dict:
    summary = {"completed": {"mean": 5.5}, "collision_rate": {"mean": 0.05}, "return": {"mean": 12.25}}
    return {"env": env, "algo": algo, "steps": 1_000_000, "steps_trained": 750_000, "seed": 0, "num_agents": 6,
            "checkpoint": "last", "checkpoint_step": 750_000,
            "evaluation": {"episodes": 20, "summary": summary}}  # fmt: skip


def test_the_table_shows_the_plateau_and_inlines_the_heldout_page(tmp_path: Path) -> None:
    dest = tmp_path / "shipped"
    (dest / "p2d").mkdir(parents=True)
    (dest / "p2d" / "ppo.record.json").write_text(json.dumps(_record("p2d", "ppo") | {"note": "resumed at 1.5M"}))
    # 12 evaluations: the last five average 0.8, the five before 0.5 (the first two are not compared)
    values = [0.0, 0.1] + [0.5] * 5 + [0.7, 0.9, 0.8, 0.8, 0.8]
    rows = ["step,time_s,key,value"] + [f"{i},1.0,train/success_rate,0.1" for i in range(3)]
    rows += [f"{(i + 1) * 1000},1.0,eval/success_rate,{v}" for i, v in enumerate(values)]
    (dest / "p2d" / "ppo.curves.csv").write_text("\n".join(rows) + "\n")
    # seven evaluations: the last three against the three before; three: too few to judge a plateau
    for algo, values in (("sac", [0.1, 0.2, 0.3, 0.6, 0.9, 0.8, 0.7]), ("td3", [0.9, 0.9, 0.9])):
        # trained on swarms up to 20, evaluated with 6: the table counts the evaluation's UAVs
        rec = _record("p2d", algo) | {"num_agents": 20}
        rec["evaluation"]["uavs"] = 6
        (dest / "p2d" / f"{algo}.record.json").write_text(json.dumps(rec))
        rows = ["step,time_s,key,value"] + [f"{i},1.0,eval/success_rate,{v}" for i, v in enumerate(values)]
        (dest / "p2d" / f"{algo}.curves.csv").write_text("\n".join(rows) + "\n")
    (dest / "p2d" / "heldout.md").write_text("# Title\n\nintro\n\n## 6 UAVs\n\n| a |\n")
    (dest / "course3d").mkdir()
    (dest / "course3d" / "heldout.md").write_text("# Course title\n\ncourses\n\n## Bars\n\n| b |\n")
    res = subprocess.run([sys.executable, "scripts/ship_policy.py", "--table", "--dest", str(dest)], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert res.returncode == 0, res.stderr
    text = (dest / "README.md").read_text()
    row = "| p2d | ppo | 750,000 of 1,000,000 | 0.80 vs 0.50 (5 + 5) | 0 | last @ 750,000 | 20 | 5.50 / 6 | 5.0% |"
    assert row in text
    assert "| p2d | sac | 750,000 of 1,000,000 | 0.80 vs 0.37 (3 + 3) | 0 | last @ 750,000 | 20 | 5.50 / 6 |" in text
    assert "| p2d | td3 | 750,000 of 1,000,000 | – |" in text
    assert "\n- p2d ppo: resumed at 1.5M\n" in text
    # the page follows the table, its sections one level down, its own title replaced
    tail = text.split("## P2D on maps training never saw", 1)[1]
    assert "intro" in tail and "\n### 6 UAVs\n" in tail and "# Title" not in text
    # then Course3D's page, the same way, after P2D's
    tail = tail.split("## Course3D on courses training never saw ([course3d/heldout.md](course3d/heldout.md))\n", 1)[1]
    assert "courses" in tail and "\n### Bars\n" in tail and "# Course title" not in text and "intro" not in tail
