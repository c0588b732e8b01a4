"""Procedural Course3D courses: determinism, validity, flyability rules, blocked legs, held-out test seeds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flightsim import course_gen as cg
from flightsim.presets import PresetError
from flightsim.scenario import load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[1]
TEST_DIR = ROOT / "scenarios" / "course3d_test"
SEEDS = [cg.training_seed(k) for k in range(12)]


@pytest.fixture(scope="module")
def courses() -> list:
    return [cg.generate_course(s) for s in SEEDS]


def test_same_seed_same_course_and_other_seeds_differ(courses: list) -> None:
    assert cg.generate_course(SEEDS[0]) == courses[0]
    firsts = {tuple(c.course.checkpoints[0].pos_ned_m) for c in courses}
    assert len(firsts) == len(courses)


def test_generated_courses_validate_and_read_back_from_their_file_text(courses: list) -> None:
    import tomllib

    for scn in courses:
        assert cg.course_problems(scn) == []
        again = parse_scenario(tomllib.loads(cg.course_toml(scn, "a comment")), "<text>")
        assert again == scn
        assert scn.seed in SEEDS and scn.fleet.count == 6 and scn.course.layer_spacing_m == 12.0


def test_courses_vary_in_size_shape_altitude_start_and_turbulence(courses: list) -> None:
    counts = {len(c.course.checkpoints) for c in courses}
    shapes = {c.description.split(": ")[1].split(" loop")[0] for c in courses}
    rules = {c.fleet.spawn.rule for c in courses if c.fleet.spawn is not None}
    severities = {c.wind.turbulence_severity for c in courses}
    alts = np.concatenate([[-cp.pos_ned_m[2] for cp in c.course.checkpoints] for c in courses])
    assert len(counts) >= 4 and len(shapes) >= 3 and rules == {"line", "grid", "circle"} and len(severities) >= 3
    assert 80.0 <= alts.min() < 100.0 and 180.0 < alts.max() <= 200.0
    kinds = {ob.shape for c in courses for ob in c.obstacles}
    assert kinds == {"box", "cylinder", "sphere"}


def test_flyability_rules_hold_on_every_course(courses: list) -> None:
    p = cg.CourseGenParams()
    for scn in courses:
        path = cg.course_path_ned_m(scn)
        legs = np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1)
        assert legs.min() >= p.loop.hard_leg_min_m
        # the heading change at a checkpoint leaves room for a 55 m turn radius: R tan(turn/2) < the legs
        turns = np.radians(cg._turn_deg(path[:, :2]))
        assert turns.max() <= np.radians(p.loop.max_turn_deg) + 1e-9
        assert (55.0 * np.tan(turns / 2.0) < 0.5 * np.minimum(legs[:-1], legs[1:])).all()
        alt_change = np.abs(np.diff(path[:, 2]))
        assert (alt_change <= p.altitude.max_grade * legs + 0.2).all()


def test_course_problems_names_an_obstacle_next_to_a_checkpoint(courses: list) -> None:
    scn = courses[0]
    cp = scn.course.checkpoints[2]
    tower = {"shape": "cylinder", "center_ned_m": [cp.pos_ned_m[0] + cp.radius_m + 20.0, cp.pos_ned_m[1], -125.0],
             "radius_m": 10.0, "height_m": 250.0}  # fmt: skip
    bad = parse_scenario({**scn.model_dump(exclude_none=True), "obstacles": [tower]}, "<bad>")
    assert cg.course_problems(bad) == ["obstacle 0 is 10 m from checkpoint 3's sphere"]


def test_blocked_legs_is_true_exactly_for_a_leg_with_an_obstacle_on_its_line(courses: list) -> None:
    scn = courses[0]
    path = cg.course_path_ned_m(scn)
    mid = 0.5 * (path[2] + path[3])  # leg 2: checkpoint 2 -> checkpoint 3
    balloon = {"shape": "sphere", "center_ned_m": [float(x) for x in mid], "radius_m": 5.0}
    one = parse_scenario({**scn.model_dump(exclude_none=True), "obstacles": [balloon]}, "<one>")
    assert cg.blocked_legs(one).tolist() == [j == 2 for j in range(len(path) - 1)]
    above = {**balloon, "center_ned_m": [mid[0], mid[1], mid[2] - 7.0]}  # 2 m over the line: clear by 0.55 m
    clear = parse_scenario({**scn.model_dump(exclude_none=True), "obstacles": [above]}, "<clear>")
    assert not cg.blocked_legs(clear).any()


def test_a_straight_leg_often_hits_something(courses: list) -> None:
    blocked = np.concatenate([cg.blocked_legs(c) for c in courses])
    assert 0.4 <= blocked.mean() <= 0.8  # measured 0.60 over 40 training seeds


def test_shipped_test_courses_are_the_held_out_seeds_generated() -> None:
    files = sorted(TEST_DIR.glob("*.toml"))
    assert [f.name for f in files] == [f"test_{s:02d}.toml" for s in cg.TEST_SEEDS]
    for seed, f in zip(cg.TEST_SEEDS, files, strict=True):
        assert seed < cg.HELDOUT_SEED_LIMIT
        shipped, drawn = load_scenario(f), cg.generate_course(seed)
        assert shipped.name == f"course3d_test_{seed:02d}" and cg.course_problems(shipped) == []
        a = np.array([c.pos_ned_m for c in shipped.course.checkpoints])
        b = np.array([c.pos_ned_m for c in drawn.course.checkpoints])
        assert a.shape == b.shape and np.abs(a - b).max() <= 0.11
        assert len(shipped.obstacles) == len(drawn.obstacles)


def test_training_seeds_are_never_test_seeds() -> None:
    assert cg.training_seed(0) == cg.HELDOUT_SEED_LIMIT
    assert min(cg.training_seed(k) for k in (0, 1, 2**31 - 2)) >= cg.HELDOUT_SEED_LIMIT
    with pytest.raises(cg.CourseGenError, match="episode seeds must be >= 0"):
        cg.training_seed(-1)


def test_bad_input_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(cg.CourseGenError, match="course seeds must be integers >= 0, got -3"):
        cg.generate_course(-3)
    bad = tmp_path / "worlds.toml"
    bad.write_text("[loop]\ncheckpoints_mn = 3\n")
    with pytest.raises(PresetError, match=r"loop.checkpoints_mn: unknown key \(did you mean 'checkpoints_min'\?\)"):
        cg.load_params(bad)
    bad.write_text("[loop]\ncheckpoints_min = 9\ncheckpoints_max = 3\n")
    with pytest.raises(PresetError, match="expected 1 <= checkpoints_min <= checkpoints_max"):
        cg.load_params(bad)
    assert cg.load_params() == cg.CourseGenParams()
