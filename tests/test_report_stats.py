"""Statistics over seeds against hand-computed values, and the report's ranking and convergence helpers."""

from __future__ import annotations

import math

import pytest

from experiments.stats import betainc, kendall_tau, mean, ranks, std, summarize, t_cdf, t_ppf


def test_mean_std_ci_of_four_values_by_hand() -> None:
    # 1, 2, 3, 4: mean 2.5; squared deviations 2.25 + 0.25 + 0.25 + 2.25 = 5, s = sqrt(5 / 3)
    s = summarize([1.0, 2.0, 3.0, 4.0])
    assert s.n == 4
    assert s.mean == pytest.approx(2.5)
    assert s.std == pytest.approx(math.sqrt(5.0 / 3.0))
    # t(0.975, 3 dof) = 3.182446; half width = 3.182446 * 1.290994 / 2 = 2.054260
    assert s.half_width == pytest.approx(2.054260, abs=1e-6)
    assert (s.ci_low, s.ci_high) == pytest.approx((0.445740, 4.554260), abs=1e-6)
    assert s.fmt(".2f") == "2.50 ± 1.29"


def test_six_seeds_like_the_paper() -> None:
    # 10, 12, 11, 13, 9, 11: mean 11, deviations^2 sum 1+1+0+4+4+0 = 10, s = sqrt(2), t(0.975, 5) = 2.570582
    s = summarize([10, 12, 11, 13, 9, 11])
    assert s.mean == pytest.approx(11.0)
    assert s.std == pytest.approx(math.sqrt(2.0))
    assert s.half_width == pytest.approx(2.570582 * math.sqrt(2.0) / math.sqrt(6.0), abs=1e-6)


def test_one_value_none_and_non_finite() -> None:
    one = summarize([3.0])
    assert one.mean == 3.0 and one.std is None and one.ci_low is None and one.fmt(".1f") == "3.0"
    none = summarize([None, float("nan"), float("inf")])
    assert none.n == 0 and none.mean is None and none.fmt() == "–"
    assert mean([None, 2.0, 4.0]) == pytest.approx(3.0)
    assert std([1.0]) is None


@pytest.mark.parametrize(
    ("df", "q"),
    [(1, 12.706205), (2, 4.302653), (3, 3.182446), (5, 2.570582), (10, 2.228139), (30, 2.042272), (1000, 1.962339)],
)
def test_t_quantiles_against_the_table(df: int, q: float) -> None:
    assert t_ppf(0.975, df) == pytest.approx(q, abs=2e-6)
    assert t_ppf(0.025, df) == pytest.approx(-q, abs=2e-6)
    assert t_cdf(q, df) == pytest.approx(0.975, abs=1e-7)


def test_incomplete_beta_closed_forms() -> None:
    # I_x(1, 1) = x; I_x(2, 1) = x^2; I_x(a, b) = 1 - I_(1-x)(b, a)
    assert betainc(1, 1, 0.3) == pytest.approx(0.3)
    assert betainc(2, 1, 0.3) == pytest.approx(0.09)
    assert betainc(2.5, 0.5, 0.7) == pytest.approx(1 - betainc(0.5, 2.5, 0.3))
    with pytest.raises(ValueError):
        t_ppf(1.0, 3)


def test_ranks_and_kendall_tau() -> None:
    assert ranks({"a": 3.0, "b": 1.0, "c": None, "d": 2.0}, lower_is_better=True) == ["b", "d", "a"]
    assert ranks({"a": 3.0, "b": 1.0}, lower_is_better=False) == ["a", "b"]
    assert kendall_tau(["a", "b", "c", "d"], ["a", "b", "c", "d"]) == pytest.approx(1.0)
    assert kendall_tau(["a", "b", "c", "d"], ["d", "c", "b", "a"]) == pytest.approx(-1.0)
    # one swapped pair of six: (5 - 1) / 6
    assert kendall_tau(["a", "b", "c", "d"], ["a", "b", "d", "c"]) == pytest.approx(4 / 6)
    # only common items count; fewer than two: undefined
    assert kendall_tau(["a", "b", "x"], ["b", "a", "y"]) == pytest.approx(-1.0)
    assert kendall_tau(["a"], ["a"]) is None


def test_convergence_step_of_a_training_curve() -> None:
    from experiments.report import convergence

    # rise from -10 to 10: 90% of it is 8, first reached at step 300
    curve = [(100, -10.0), (200, 0.0), (300, 9.0), (400, 10.0), (500, 9.5)]
    assert convergence(curve) == (300, 9.0)
    assert convergence([(100, 1.0)]) == (100, 1.0)
    assert convergence([]) is None
