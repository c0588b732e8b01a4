"""Learning bars: does a set of policies meet the bars of issue 15 (P2D) or 16 (Course3D) on cases they never saw?

P2D: the bars live in ``experiments/presets/p2d_bars.toml`` (:class:`P2DBars`). :func:`check_p2d_bars`
takes the policies x test-maps :class:`experiments.table.Table` of the 6-UAV maps and, for the best
algorithm, the table of the 20-UAV scenarios, and returns one :class:`Bar` per bar and policy.
Course3D: ``experiments/presets/course3d_bars.toml`` (:class:`Course3DBars`), :func:`check_course3d_bars`
over the tables of the shipped course, the test courses and the shipped course at a higher turbulence
severity. Policies named in ``baselines`` (the scripted pilot) are not judged as algorithms; Course3D
has bars of its own for the baseline. Shares are 0..1, pooled over each policy's cells as the
table's means are (every cell has the same UAV count).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from experiments.table import Table
from flightsim.presets import load_sections

BARS_PATH = Path(__file__).resolve().parent / "presets" / "p2d_bars.toml"
COURSE3D_BARS_PATH = Path(__file__).resolve().parent / "presets" / "course3d_bars.toml"


@dataclass(frozen=True)
class _Each:
    at_target_min: float
    """Every algorithm: at least this share of UAVs at target."""
    collision_max: float
    """Every algorithm: at most this share of UAVs crashed."""
    path_over_astar_max: float
    """Every algorithm: mean path flown / A* length of the arrivals at most this."""


@dataclass(frozen=True)
class _Best:
    at_target_min: float
    """The best algorithm: at least this share at target."""
    collision_max: float
    """The best algorithm: at most this share crashed."""
    n20_at_target_min: float
    """The best algorithm with 20 UAVs: at least this share at target on each 20-UAV scenario."""


@dataclass(frozen=True)
class _Speed:
    av_spread_min_m_s: float
    """The largest minus the smallest algorithm's mean average velocity, at least this, m/s."""


@dataclass(frozen=True)
class P2DBars:
    """The bars (``experiments/presets/p2d_bars.toml``)."""

    each: _Each
    best: _Best
    speed: _Speed

    @classmethod
    def load(cls, path: str | Path = BARS_PATH) -> P2DBars:
        """Read a bars file (PresetError naming the file and key on bad input)."""
        return cls(**load_sections(path, {"each": _Each, "best": _Best, "speed": _Speed}))


@dataclass(frozen=True)
class Bar:
    """One bar for one policy (or for the set of policies: ``policy`` "all")."""

    name: str
    policy: str
    value: float | None
    threshold: float
    passed: bool
    at_least: bool
    """The bar is a minimum (True) or a maximum (False)."""

    def line(self) -> str:
        op = ">=" if self.at_least else "<="
        v = "n/a" if self.value is None else f"{self.value:.3f}"
        return f"{'PASS' if self.passed else 'FAIL'} {self.name} [{self.policy}]: {v} (bar {op} {self.threshold:g})"


class _Judge:
    """Collects :class:`Bar` s: a figure against a minimum or a maximum (a missing figure fails)."""

    def __init__(self) -> None:
        self.bars: list[Bar] = []

    def at_least(self, name: str, pol: str, v: float | None, t: float) -> None:
        self.bars.append(Bar(name, pol, v, t, v is not None and v >= t - 1e-12, True))

    def at_most(self, name: str, pol: str, v: float | None, t: float) -> None:
        self.bars.append(Bar(name, pol, v, t, v is not None and v <= t + 1e-12, False))

    def each_scenario(self, name: str, table: Table, pol: str, t: float) -> None:
        """``at_least`` on pol's share at target in every scenario of table (``name <scenario>``)."""
        for s in table.scenarios:
            try:
                v: float | None = table.cell(pol, s).at_target
            except KeyError:
                v = None
            self.at_least(f"{name} {s}", pol, v, t)


def best_policy(n6: Table, baselines: tuple[str, ...] = ("scripted",)) -> str | None:
    """The algorithm with the most UAVs at target on the 6-UAV maps (fewer collisions breaks a tie)."""
    algos = [p for p in n6.policies if p not in baselines]
    if not algos:
        return None
    return max(algos, key=lambda p: (n6.mean(p, "at_target") or 0.0, -(n6.mean(p, "collision_rate") or 1.0)))


def check_p2d_bars(
    n6: Table, n20: Table | None = None, bars: P2DBars | None = None, baselines: tuple[str, ...] = ("scripted",)
) -> list[Bar]:
    """Every bar of ``bars`` (default: the preset) for the policies of ``n6`` (and the best one's cells of
    ``n20``, when given; a bar on a missing figure fails)."""
    b = bars if bars is not None else P2DBars.load()
    j = _Judge()
    at_least, at_most = j.at_least, j.at_most
    algos = [p for p in n6.policies if p not in baselines]
    for p in algos:
        at_least("each.at_target", p, n6.mean(p, "at_target"), b.each.at_target_min)
        at_most("each.collision", p, n6.mean(p, "collision_rate"), b.each.collision_max)
        at_most("each.path_over_astar", p, n6.mean(p, "path_over_astar"), b.each.path_over_astar_max)
    best = best_policy(n6, baselines)
    if best is not None:
        at_least("best.at_target", best, n6.mean(best, "at_target"), b.best.at_target_min)
        at_most("best.collision", best, n6.mean(best, "collision_rate"), b.best.collision_max)
        if n20 is not None:
            j.each_scenario("best.n20_at_target", n20, best, b.best.n20_at_target_min)
    avs = [v for p in algos if (v := n6.mean(p, "av_m_s")) is not None]
    if len(avs) >= 2:
        at_least("speed.av_spread", "all", max(avs) - min(avs), b.speed.av_spread_min_m_s)
    return j.bars


@dataclass(frozen=True)
class _C3Shares:
    at_target_min: float
    """On the shipped course: at least this share of UAVs through all checkpoints."""
    collision_max: float
    """On the shipped course: at most this share crashed."""


@dataclass(frozen=True)
class _C3Many:
    count: int
    """At least this many algorithms ..."""
    at_target_min: float
    """... with at least this share through on the shipped course."""


@dataclass(frozen=True)
class _C3Best:
    test_at_target_min: float
    """The best algorithm: at least this share through on every test course."""
    severe_at_target_min: float
    """The best algorithm: at least this share through on the shipped course at the higher turbulence severity."""


@dataclass(frozen=True)
class Course3DBars:
    """The Course3D bars (``experiments/presets/course3d_bars.toml``)."""

    each: _C3Shares
    """Every algorithm."""
    many: _C3Many
    best: _C3Best
    baseline: _C3Shares
    """The scripted pilot."""

    @classmethod
    def load(cls, path: str | Path = COURSE3D_BARS_PATH) -> Course3DBars:
        """Read a bars file (PresetError naming the file and key on bad input)."""
        sections = {"each": _C3Shares, "many": _C3Many, "best": _C3Best, "baseline": _C3Shares}
        return cls(**load_sections(path, sections))


def check_course3d_bars(
    shipped: Table,
    tests: Table,
    severe: Table | None = None,
    bars: Course3DBars | None = None,
    baselines: tuple[str, ...] = ("scripted",),
) -> list[Bar]:
    """Every bar of ``bars`` (default: the preset): ``shipped`` the policies on the shipped course (one
    cell each), ``tests`` on the test courses, ``severe`` the shipped course at the higher turbulence
    severity (the best algorithm's cell is judged; a bar on a missing figure fails). The best algorithm
    is the one with the most UAVs through over the shipped course and the test courses (the mean over
    those cells; fewer collisions breaks a tie)."""
    b = bars if bars is not None else Course3DBars.load()
    j = _Judge()
    for p in shipped.policies:
        shares, kind = (b.baseline, "baseline") if p in baselines else (b.each, "each")
        j.at_least(f"{kind}.at_target", p, shipped.mean(p, "at_target"), shares.at_target_min)
        j.at_most(f"{kind}.collision", p, shipped.mean(p, "collision_rate"), shares.collision_max)
    algos = [p for p in shipped.policies if p not in baselines]
    if algos:
        n = sum((shipped.mean(p, "at_target") or 0.0) >= b.many.at_target_min - 1e-12 for p in algos)
        j.at_least(f"many.at_target (algorithms >= {b.many.at_target_min:g})", "all", float(n), float(b.many.count))
        best = best_policy(Table(cells=shipped.cells + tests.cells), baselines)
        assert best is not None
        j.each_scenario("best.test_at_target", tests, best, b.best.test_at_target_min)
        sv = severe.mean(best, "at_target") if severe is not None else None
        j.at_least("best.severe_at_target", best, sv, b.best.severe_at_target_min)
    return j.bars
