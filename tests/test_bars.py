"""experiments.bars: issue 15's P2D bars and issue 16's Course3D bars on hand-built tables (known answers)."""

from __future__ import annotations

from pathlib import Path

import pytest

from experiments.bars import Course3DBars, P2DBars, best_policy, check_course3d_bars, check_p2d_bars
from experiments.table import Cell, Table
from flightsim.presets import PresetError


def cell(policy: str, scn: str, at: float, col: float, path: float | None, av: float) -> Cell:
    return Cell(policy=policy, scenario=scn, episodes=5, uavs=6, at_target=at, collision_rate=col,
                path_over_astar=path, av_m_s=av, completed_mean=6 * at)  # fmt: skip


def n6_table() -> Table:
    # ppo: means 0.9 at target, 0.05 crashed, 1.15 x; trpo: 0.975, 0.025, 1.05 x; scripted: perfect
    return Table(cells=[
        cell("ppo", "a", 1.0, 0.0, 1.1, 0.45), cell("ppo", "b", 0.8, 0.1, 1.2, 0.43),
        cell("trpo", "a", 1.0, 0.0, 1.0, 0.40), cell("trpo", "b", 0.95, 0.05, 1.1, 0.42),
        cell("scripted", "a", 1.0, 0.0, 0.95, 0.5), cell("scripted", "b", 1.0, 0.0, 0.95, 0.5),
    ], episodes=5)  # fmt: skip


def test_bars_on_a_hand_built_table() -> None:
    n6 = n6_table()
    assert best_policy(n6) == "trpo"  # the scripted baseline is shown, not judged
    n20 = Table(cells=[cell("trpo", "m1", 0.85, 0.1, 1.1, 0.4), cell("trpo", "m7", 0.75, 0.2, 1.1, 0.4)])
    got = {(b.name, b.policy): b for b in check_p2d_bars(n6, n20)}
    assert got[("each.at_target", "ppo")].value == pytest.approx(0.9) and got[("each.at_target", "ppo")].passed
    assert got[("each.path_over_astar", "ppo")].value == pytest.approx(1.15)
    assert got[("best.at_target", "trpo")].value == pytest.approx(0.975) and got[("best.at_target", "trpo")].passed
    assert got[("best.collision", "trpo")].value == pytest.approx(0.025) and got[("best.collision", "trpo")].passed
    assert got[("best.n20_at_target m1", "trpo")].passed and not got[("best.n20_at_target m7", "trpo")].passed
    # mean AV: ppo 0.44, trpo 0.41 -> spread 0.03 >= 0.02
    assert got[("speed.av_spread", "all")].value == pytest.approx(0.03) and got[("speed.av_spread", "all")].passed
    assert not any(p == "scripted" for _, p in got)
    assert "FAIL best.n20_at_target m7 [trpo]: 0.750 (bar >= 0.8)" in [b.line() for b in got.values()]


def test_a_policy_above_the_collision_bar_fails_it() -> None:
    n6 = Table(cells=[cell("sac", "a", 0.85, 0.15, 1.1, 0.3)])
    got = {b.name: b for b in check_p2d_bars(n6)}
    assert got["each.at_target"].passed and not got["each.collision"].passed and not got["best.collision"].passed


def test_a_bad_bars_file_is_one_clear_error(tmp_path: Path) -> None:
    f = tmp_path / "bars.toml"
    f.write_text("[each]\nat_target_min = 0.8\ncollision_max = 0.1\npath_over_astar_max = 1.3\nbogus = 1\n")
    with pytest.raises(PresetError, match="bogus: unknown key"):
        P2DBars.load(f)


def test_a_written_table_reads_back_equal(tmp_path: Path) -> None:
    t = n6_table()
    t.write(tmp_path)
    back = Table.read(tmp_path)
    assert back.cells == t.cells and back.episodes == t.episodes
    assert [(b.name, b.policy, b.value) for b in check_p2d_bars(back)] == [
        (b.name, b.policy, b.value) for b in check_p2d_bars(t)
    ]


def test_the_intervals_over_the_maps_are_t_intervals_of_the_map_means() -> None:
    # at target 0.6, 0.8, 1.0 on three maps: mean 0.8, s 0.2, t(0.975, 2) = 4.3027 -> half 0.4969,
    # the upper end cut to 100 %
    t = Table(cells=[cell("ppo", m, at, 0.0, None, 0.5) for m, at in (("a", 0.6), ("b", 0.8), ("c", 1.0))])
    lines = t.intervals_markdown().splitlines()
    header = ("| policy | n | UAVs at target | collision rate | mid-air collision rate (with another UAV) | "
              "path / A* (arrivals) | average velocity (m/s) |")  # fmt: skip
    assert lines[0] == header
    # no arrivals' path anywhere and no mid-air share kept (cells of an older table): no value; the same
    # velocity everywhere: a zero-width interval
    assert lines[2] == "| ppo | 3 | 80.0 % [30.3 %, 100.0 %] | 0.0 % [0.0 %, 0.0 %] | – | – | 0.50 [0.50, 0.50] |"


def test_course3d_bars_on_hand_built_tables() -> None:
    # shipped course: ppo 5/6 through, sac 4/6 (exactly: passes >= 4/6), ddpg 3/6, trpo 6/6, scripted 5/6 with a crash
    shipped = Table(cells=[
        cell("ppo", "course3d", 5 / 6, 1 / 12, None, 23.0), cell("sac", "course3d", 4 / 6, 0.1, None, 23.0),
        cell("ddpg", "course3d", 3 / 6, 0.3, None, 23.0), cell("trpo", "course3d", 1.0, 0.0, None, 23.0),
        cell("scripted", "course3d", 5 / 6, 1 / 120, None, 23.0),
    ], episodes=20)  # fmt: skip
    # tests: trpo is the best over both tables; it falls below 4/6 on test_02
    tests = Table(cells=[
        cell("ppo", "test_01", 0.8, 0.1, None, 23.0), cell("ppo", "test_02", 0.8, 0.1, None, 23.0),
        cell("trpo", "test_01", 1.0, 0.0, None, 23.0), cell("trpo", "test_02", 0.5, 0.4, None, 23.0),
    ], episodes=5)  # fmt: skip
    severe = Table(cells=[cell("trpo", "course3d", 0.7, 0.2, None, 23.0)])
    got = {(b.name, b.policy): b for b in check_course3d_bars(shipped, tests, severe)}
    assert got[("each.at_target", "sac")].passed and not got[("each.at_target", "ddpg")].passed
    assert got[("each.collision", "sac")].passed and not got[("each.collision", "ddpg")].passed
    # ppo (0.833...) and trpo reach 5/6: 2 of the 3 needed
    many = got[("many.at_target (algorithms >= 0.8333)", "all")]
    assert many.value == 2 and not many.passed
    assert got[("best.test_at_target test_01", "trpo")].passed
    assert not got[("best.test_at_target test_02", "trpo")].passed
    assert got[("best.severe_at_target", "trpo")].value == pytest.approx(0.7)
    assert got[("baseline.at_target", "scripted")].passed and not got[("baseline.collision", "scripted")].passed
    # without the severe table the best algorithm's severity bar fails (a missing figure)
    assert not {b.name: b for b in check_course3d_bars(shipped, tests)}["best.severe_at_target"].passed
    assert Course3DBars.load().many.count == 3
