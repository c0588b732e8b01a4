"""The paper's tables as data: the loader, cells checked against the paper's text."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from experiments.paper_data import TABLES, PaperDataError, load_all, load_table

ROOT = Path(__file__).resolve().parents[1]
_PAPER = "seed/000_09faf9ca739d3cc6.txt"
PAPER_TEXT = next((p for p in (ROOT / "shared" / _PAPER, ROOT.parent / "shared" / _PAPER) if p.is_file()), None)
ALGOS = ("ddpg", "sac", "ppo", "trpo", "maddpg")


def test_every_table_loads_with_its_columns() -> None:
    tables = load_all()
    assert set(tables) == set(TABLES)
    sizes = {"table4": 30, "tableA3": 50, "tableA4": 100, "p2d_ohp": 15, "table5": 5, "table6": 5, "table7": 10}
    sizes |= {"tableA1": 15, "tableA2": 15, "tableA5": 10, "tableA6": 10, "tableA7": 10}
    for name, n in sizes.items():
        assert len(tables[name].rows) == n, name


@pytest.mark.parametrize(
    ("table", "column", "match", "value"),
    [
        # copied by hand from the paper's text
        ("table4", "time_s", {"algo": "sac", "uav": 3}, 154.0),
        ("table4", "steps_sd", {"algo": "maddpg", "uav": 6}, 1.1),
        ("table4", "time_s", {"algo": "ppo", "uav": 4}, 51.0),  # printed '051 (±1.6)'
        ("tableA3", "time_s", {"algo": "sac", "uav": 3}, "∞"),
        ("tableA3", "steps", {"algo": "ddpg", "uav": 7}, "X"),
        ("tableA3", "steps", {"algo": "trpo", "uav": 3}, 166.0),
        ("tableA4", "time_s", {"algo": "ppo", "uav": 17}, 142.0),
        ("tableA4", "time_s", {"algo": "maddpg", "uav": 17}, "∞"),
        ("p2d_ohp", "ohp_pct", {"table": "A4", "algo": "ppo"}, 49.0),
        ("table5", "act_s", {"algo": "ddpg"}, 1241.34),
        ("table5", "reward_sd", {"algo": "maddpg"}, 4.34),
        ("table6", "dtg", {"algo": "ppo"}, 1.542),
        ("table7", "steps_to_converge", {"env": "u3d", "algo": "ppo"}, 1606507.0),
        ("table7", "reward_per_10k_steps", {"env": "p2d", "algo": "sac"}, 6.917),
        ("tableA1", "maddpg", {"checkpoint": "Total"}, 1258.05),
        ("tableA2", "trpo", {"checkpoint": "CP9"}, 10.703),
        ("tableA5", "ppo", {"map": 7}, 1.984),
        ("tableA6", "coverage_pct", {"map": 4}, 70.0),
        ("tableA7", "maddpg", {"map": 6}, 1.996),
    ],
)
def test_cells_against_the_paper(table: str, column: str, match: dict[str, object], value: object) -> None:
    assert load_table(table).value(column, **match) == value  # type: ignore[arg-type]


def test_internal_consistency_noted_in_the_readme() -> None:
    a1, t5, a2, t6 = (load_table(n) for n in ("tableA1", "table5", "tableA2", "table6"))
    for a in ALGOS:
        rows = [r for r in a1.rows if r["checkpoint"] != "Total"]
        assert sum(float(r[a]) for r in rows) == pytest.approx(float(a1.value(a, checkpoint="Total")), abs=0.006)
        assert a1.value(a, checkpoint="Total") == t5.value("act_s", algo=a)
        assert a2.value(a, checkpoint="Total") == t6.value("tdc", algo=a)
        # Table 7's reward / 10k steps is Table 5's reward over the U3D steps to converge (in 10k)
        t7 = load_table("table7")
        ratio = float(t5.value("reward", algo=a)) / (float(t7.value("steps_to_converge", env="u3d", algo=a)) / 1e4)
        assert ratio == pytest.approx(float(t7.value("reward_per_10k_steps", env="u3d", algo=a)), abs=0.003)


def test_lookup_errors() -> None:
    t = load_table("table5")
    with pytest.raises(PaperDataError, match="no column"):
        t.value("nope", algo="ddpg")
    with pytest.raises(PaperDataError, match="0 rows"):
        t.value("act_s", algo="a2c")
    assert t.number("act_s", algo="a2c") is None
    assert load_table("tableA3").number("time_s", algo="sac", uav=3) is None  # a mark, not a number
    with pytest.raises(PaperDataError, match="not found"):
        load_table("table99")


def _text_rows(text: str, caption: str) -> list[list[str]]:
    """The '|'-separated rows after the second occurrence of a caption line (the table itself)."""
    lines = text.splitlines()
    start = [i for i, line in enumerate(lines) if line.strip() == caption][-1]
    rows = []
    for line in lines[start + 1 :]:
        if line.startswith(("Appendix", "Table ", "Figure ")):
            break
        if "|" in line:
            rows.append([c.strip() for c in line.strip().strip("|").split("|")])
    return rows


@pytest.mark.skipif(PAPER_TEXT is None, reason="the paper's text (shared/seed/...) is not in this checkout")
def test_every_cell_of_the_simple_tables_matches_the_text() -> None:
    assert PAPER_TEXT is not None
    text = PAPER_TEXT.read_text(encoding="utf-8")
    num = re.compile(r"^([\d.,]+)(?: \(±([\d.]+)\))?$")

    def parse(cell: str) -> list[float]:
        m = num.match(cell.lstrip("±"))
        assert m, cell
        return [float(g.replace(",", "")) for g in m.groups() if g is not None]

    checked = 0
    for name, caption in (("tableA1", "Table A1."), ("tableA2", "Table A2.")):
        t = load_table(name)
        for r in _text_rows(text, caption):
            if r[0].startswith(("CP", "Total")):
                for a, cell in zip(ALGOS, r[1:6], strict=True):
                    assert [float(t.value(a, checkpoint=r[0]))] == parse(cell)
                    checked += 1
    for name, caption in (("tableA5", "Table A5."), ("tableA6", "Table A6."), ("tableA7", "Table A7.")):
        t = load_table(name)
        for r in _text_rows(text, caption):
            if re.match(r"Map \d", r[0]):
                m = int(r[0].split()[1])
                assert t.value("coverage_pct", map=m) == float(r[1].rstrip("%"))
                for a, cell in zip(("sac", "ppo", "ddpg", "trpo", "maddpg"), r[2:7], strict=True):
                    assert [float(t.value(a, map=m))] == parse(cell)
                    checked += 1
    for name, caption, cols in (
        ("table5", "Table 5.", ("act_s", "act_sd", "ohp_pct", "ohp_sd", "reward", "reward_sd")),
        ("table6", "Table 6.", ("tdc", "tdc_sd", "dtg", "dtg_sd", "av", "av_sd")),
    ):
        t = load_table(name)
        for r in _text_rows(text, caption):
            if r[0].lower() in ALGOS:
                got = [float(t.value(c, algo=r[0].lower())) for c in cols]
                assert got == [v for cell in r[1:4] for v in parse(cell)]
                checked += 3
    t7 = load_table("table7")
    for r in _text_rows(text, "Table 7."):
        if r[0] in ("P2D", "U3D"):
            cols = ("convergence_episodes", "training_time_h", "steps_to_converge", "reward_per_10k_steps", "reward_sd")
            got = [float(t7.value(c, env=r[0].lower(), algo=r[1].lower())) for c in cols]
            assert got == [parse(c)[0] for c in r[2:7]]
            checked += 5
    assert checked == 30 * 5 + 30 * 5 + 30 + 50


@pytest.mark.skipif(PAPER_TEXT is None, reason="the paper's text (shared/seed/...) is not in this checkout")
def test_tables_a3_a4_and_4_match_the_text() -> None:
    assert PAPER_TEXT is not None
    text = PAPER_TEXT.read_text(encoding="utf-8")
    order = ("sac", "ppo", "ddpg", "trpo", "maddpg")
    for name, caption in (("tableA3", "Table A3."), ("tableA4", "Table A4.")):
        lines = text.splitlines()
        start = [i for i, line in enumerate(lines) if line.strip() == caption][-1]
        end = next(i for i in range(start + 1, len(lines)) if lines[i].startswith("Appendix"))
        blob = " ".join(line.strip() for line in lines[start + 1 : end])
        t = load_table(name)
        found = 0
        for m in re.finditer(r"UAV (\d+) \| Time \(s\) \|(.*?)Steps \|(.*?)(?=UAV \d+ \||Obstacle)", blob):
            times = [x.strip() for x in m.group(2).split("|") if x.strip()]
            steps = [x.strip() for x in m.group(3).split("|") if x.strip()]
            for a, tv, sv in zip(order, times, steps, strict=True):
                for col, raw in (("time_s", tv), ("steps", sv)):
                    want: object = raw if raw in ("X", "∞") else float(raw)
                    assert t.value(col, algo=a, uav=int(m.group(1))) == want, (name, a, m.group(1), col)
            found += 1
        assert found == {"tableA3": 10, "tableA4": 20}[name]
    t4 = load_table("table4")
    for r in _text_rows(text, "Table 4."):
        if r[0] in ("SAC", "PPO", "TRPO", "DDPG", "MADDPG"):
            first = 1 if float(t4.value("time_s", algo=r[0].lower(), uav=1)) == float(r[1].split()[0]) else 4
            for k in range(3):
                tv, sv = r[1 + 2 * k], r[2 + 2 * k]
                uav = first + k
                got = [t4.value(c, algo=r[0].lower(), uav=uav) for c in ("time_s", "time_sd", "steps", "steps_sd")]
                want = [float(x) for x in re.findall(r"[\d.]+", tv) + re.findall(r"[\d.]+", sv)]
                assert got == want, (r[0], uav)
