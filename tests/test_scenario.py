"""Scenario files: the shipped ones validate, and every kind of bad input gives one clear line, exit 2."""

from __future__ import annotations

import copy
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flightsim.scenario import ScenarioError, apply_overrides, coverage, load_scenario, parse_scenario, start_poses
from swarmcli.main import main

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted((ROOT / "scenarios").rglob("*.toml"))


def _base() -> dict[str, Any]:
    return tomllib.loads((ROOT / "scenarios" / "course3d.toml").read_text())


def _dump(data: dict[str, Any]) -> str:
    """A tiny TOML writer for the test cases (tables, arrays of tables, scalars, lists)."""

    def val(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace('"', '\\"') + '"'
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)

    lines: list[str] = []

    def table(prefix: str, d: dict[str, Any]) -> None:
        subs = []
        for k, v in d.items():
            if isinstance(v, dict):
                subs.append((k, v, False))
            elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
                subs.append((k, v, True))
            else:
                lines.append(f"{k} = {val(v)}")
        for k, v, is_array in subs:
            name = f"{prefix}.{k}" if prefix else k
            if is_array:
                for item in v:
                    lines.append(f"\n[[{name}]]")
                    table(name, item)
            else:
                lines.append(f"\n[{name}]")
                table(name, v)

    table("", data)
    return "\n".join(lines) + "\n"


def _planar() -> dict[str, Any]:
    return {
        "name": "planar",
        "origin": {"lat_deg": 0.0, "lon_deg": 0.0},
        "world": {
            "dimension": 2,
            "north_m": [0.0, 40.0],
            "east_m": [0.0, 40.0],
            "grid": {"cell_m": 10.0, "rows": ["....", ".##.", "....", "...."]},
        },
        "obstacles": [{"shape": "cylinder", "center_ned_m": [35.0, 35.0], "radius_m": 2.0}],
        "fleet": {
            "count": 2,
            "airspeed_m_s": 2.0,
            "min_separation_m": 1.0,
            "starts": [{"pos_ned_m": [5.0, 5.0]}, {"pos_ned_m": [5.0, 15.0]}],
        },
        "course": {
            "goals": [{"pos_ned_m": [35.0, 5.0], "radius_m": 1.0}, {"pos_ned_m": [35.0, 15.0], "radius_m": 1.0}]
        },
    }


def _set(d: dict[str, Any], path: str, value: Any) -> dict[str, Any]:
    d = copy.deepcopy(d)
    node: Any = d
    parts = path.replace("]", "").replace("[", ".").split(".")
    for p in parts[:-1]:
        node = node[int(p)] if p.isdigit() else node.setdefault(p, {})
    last = parts[-1]
    if value is _DELETE:
        del node[int(last) if last.isdigit() else last]
    elif last.isdigit():
        node[int(last)] = value
    else:
        node[last] = value
    return d


_DELETE = object()


def _obstacle_centre(i: int) -> list[float]:
    return list(_base()["obstacles"][i]["center_ned_m"])


# (case id, base builder, key path to change, new value, expected key path in message, expected text)
CASES: list[tuple[str, Any, str, Any, str, str]] = [
    ("count-wrong-type", _base, "fleet.count", "six", "fleet.count", "expected a valid integer"),
    ("lat-wrong-type", _base, "origin.lat_deg", "north", "origin.lat_deg", "expected a valid number"),
    ("bool-wrong-type", _base, "ground.enabled", "yes", "ground.enabled", "expected a valid boolean"),
    (
        "vector-wrong-type",
        _base,
        "course.checkpoints[2].pos_ned_m",
        [1.0, "x", 3.0],
        "course.checkpoints[2].pos_ned_m[1]",
        "expected a valid number",
    ),
    ("table-wrong-type", _base, "wind", 3, "wind", "expected a valid dictionary"),
    ("missing-origin", _base, "origin", _DELETE, "origin", "missing required key"),
    ("missing-count", _base, "fleet.count", _DELETE, "fleet.count", "missing required key"),
    ("missing-cyl-radius", _base, "obstacles[0].radius_m", _DELETE, "obstacles[0].radius_m", "missing required key"),
    ("missing-cyl-height", _base, "obstacles[0].height_m", _DELETE, "obstacles[0].height_m", "3D cylinders"),
    ("unknown-key-typo", _base, "fleet.cuont", 6, "fleet.cuont", "did you mean 'count'"),
    ("unknown-top-key", _base, "extras", 1, "extras", "unknown key"),
    ("unknown-obstacle-key", _base, "obstacles[1].colour", "red", "obstacles[1].colour", "unknown key"),
    ("unknown-shape", _base, "obstacles[0].shape", "cone", "obstacles[0]", "unknown shape 'cone'"),
    ("lat-out-of-range", _base, "origin.lat_deg", 95.0, "origin.lat_deg", "less than or equal to 89"),
    ("count-zero", _base, "fleet.count", 0, "fleet.count", "greater than or equal to 1"),
    (
        "turbulence-out-of-range",
        _base,
        "wind.turbulence_severity",
        9,
        "wind.turbulence_severity",
        "less than or equal to 7",
    ),
    (
        "radius-negative",
        _base,
        "course.checkpoints[0].radius_m",
        -5.0,
        "course.checkpoints[0].radius_m",
        "greater than 0",
    ),
    (
        "rays-too-wide",
        _base,
        "sensors.rays.half_angle_deg",
        200.0,
        "sensors.rays.half_angle_deg",
        "less than or equal to 180",
    ),
    ("bounds-reversed", _base, "world.north_m", [100.0, -100.0], "world.north_m", "min < max"),
    ("vector-length", _base, "obstacles[2].center_ned_m", [1.0, 2.0], "obstacles[2].center_ned_m", "expected 3 values"),
    ("spawn-overlap", _base, "fleet.spawn.spacing_m", 1.0, "fleet.spawn (UAV 1)", "overlaps UAV 0"),
    ("control-rate", _base, "timing.control_hz", 7.0, "timing.control_hz", "divides physics_hz"),
    (
        "unknown-aircraft",
        _base,
        "fleet.aircraft",
        "cessna9000",
        "fleet.aircraft",
        "unknown aircraft model 'cessna9000'",
    ),
    (
        "checkpoint-in-obstacle",
        _base,
        "course.checkpoints[3].pos_ned_m",
        _obstacle_centre(0),
        "course.checkpoints[3].pos_ned_m",
        "inside obstacle obstacles[0] (cylinder)",
    ),
    (
        "goal-in-obstacle",
        _base,
        "course.goal.pos_ned_m",
        _obstacle_centre(1),
        "course.goal.pos_ned_m",
        "inside obstacle obstacles[1] (box)",
    ),
    (
        "checkpoint-outside",
        _base,
        "course.checkpoints[0].pos_ned_m",
        [5000.0, 0.0, -100.0],
        "course.checkpoints[0].pos_ned_m",
        "outside the world",
    ),
    (
        "start-below-ground",
        _base,
        "fleet.spawn.center_ned_m",
        [-250.0, 0.0, 5.0],
        "fleet.spawn (UAV 0)",
        "outside the world",
    ),
    (
        "start-in-obstacle",
        _base,
        "fleet.spawn.center_ned_m",
        _obstacle_centre(1),
        "fleet.spawn (UAV",
        "inside obstacle obstacles[1]",
    ),
    (
        "starts-and-spawn",
        _base,
        "fleet.starts",
        [{"pos_ned_m": [0.0, 0.0, -100.0]}] * 6,
        "fleet",
        "exactly one of 'starts' or 'spawn'",
    ),
    ("no-goal", _base, "course.goal", _DELETE, "course", "exactly one of 'goal' or 'goals'"),
    (
        "planar-sphere",
        _planar,
        "obstacles[0]",
        {"shape": "sphere", "center_ned_m": [30.0, 30.0], "radius_m": 1.0},
        "obstacles[0].shape",
        "not allowed in a 2D world",
    ),
    ("planar-grid-row", _planar, "world.grid.rows[2]", "...", "world.grid.rows[2]", "expected 4 cells"),
    ("planar-grid-char", _planar, "world.grid.rows[3]", "..x.", "world.grid.rows[3]", "only '#' and '.'"),
    (
        "planar-starts-identical",
        _planar,
        "fleet.starts[1].pos_ned_m",
        [5.0, 5.0],
        "fleet.starts[1].pos_ned_m",
        "overlaps UAV 0: 0.00 m apart",
    ),
    (
        "planar-start-in-grid",
        _planar,
        "fleet.starts[0].pos_ned_m",
        [25.0, 15.0],
        "fleet.starts[0].pos_ned_m",
        "inside obstacle world.grid cell",
    ),
    (
        "planar-goals-count",
        _planar,
        "course.goals",
        [{"pos_ned_m": [35.0, 5.0], "radius_m": 1.0}],
        "course.goals",
        "expected 2 goals",
    ),
    ("planar-starts-count", _planar, "fleet.count", 3, "fleet.starts", "expected 3 start poses"),
    ("layers-negative", _base, "course.layer_spacing_m", -1.0, "course.layer_spacing_m", "greater than or equal"),
    ("layers-2d", _planar, "course.layer_spacing_m", 1.0, "course.layer_spacing_m", "need a 3D world"),
    ("layers-too-wide", _base, "course.layer_spacing_m", 500.0, "course.layer_spacing_m", "span +-"),
]


@pytest.mark.parametrize(("case", "build", "key", "value", "where", "text"), CASES, ids=[c[0] for c in CASES])
def test_bad_scenario_gives_one_clear_line(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    case: str,
    build: Any,
    key: str,
    value: Any,
    where: str,
    text: str,
) -> None:
    f = tmp_path / f"{case}.toml"
    f.write_text(_dump(_set(build(), key, value)))
    assert main(["scenario", "check", str(f)]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert str(f) in lines[0]
    assert f": {where}" in lines[0], lines[0]
    assert text in lines[0], lines[0]
    assert "Traceback" not in err


@pytest.mark.parametrize(
    ("content", "text"),
    [
        (b"name = 'x'\n[origin\nlat_deg = 1\n", "not valid TOML"),
        (b"\xff\xfe\x00binary\x00", "not a UTF-8 text file"),
        (b"", "name: missing required key (+4 more)"),
    ],
    ids=["not-toml", "binary", "empty"],
)
def test_unreadable_files(tmp_path: Path, capsys: pytest.CaptureFixture[str], content: bytes, text: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_bytes(content)
    assert main(["scenario", "check", str(f)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(f) in err[0] and text in err[0], err


def test_missing_file_and_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenario", "check", str(tmp_path / "nope.toml")]) == 2
    assert main(["scenario", "show", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"error: {tmp_path / 'nope.toml'}: no such file",
        f"error: {tmp_path}: is a directory, expected a scenario .toml file",
    ]


def test_cli_subprocess_exit_code_and_no_traceback(tmp_path: Path) -> None:
    f = tmp_path / "typo.toml"
    f.write_text(_dump(_set(_base(), "timing.phyiscs_hz", 100.0)))
    proc = subprocess.run(
        [sys.executable, "-m", "swarmcli", "scenario", "check", str(f)], capture_output=True, text=True, check=False
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0
    assert "timing.phyiscs_hz: unknown key (did you mean 'physics_hz'?)" in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_scenarios_check(path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenario", "check", str(path)]) == 0
    assert capsys.readouterr().out.startswith(f"ok: {path}")


def test_show_summary(course3d_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenario", "show", str(course3d_path)]) == 0
    out = capsys.readouterr().out
    assert "3D, 2600 m N x 2000 m E, ceiling 400 m" in out
    assert "6 x aerosonde_uav" in out
    assert "14 checkpoints + goal" in out
    assert "15 (3 planes" in out and "±70°" in out and "250 m" in out


def test_spawn_line_geometry() -> None:
    scn = parse_scenario(_base())
    p = np.array([s.pos_ned_m for s in start_poses(scn)])
    # heading north: abreast along east, 30 m apart, centred on the spawn point
    np.testing.assert_allclose(p[:, 0], -250.0)
    np.testing.assert_allclose(np.diff(p[:, 1]), 30.0)
    np.testing.assert_allclose(p[:, 1].mean(), 0.0, atol=1e-9)
    np.testing.assert_allclose(p[:, 2], -100.0)


def test_grid_coverage_exact() -> None:
    d = _planar()
    d["obstacles"] = []
    assert coverage(parse_scenario(d)) == pytest.approx(2 / 16)


def test_box_coverage_estimate() -> None:
    d = _planar()
    del d["world"]["grid"]
    # a 20 x 10 m box rotated 90°, in a 40 x 40 m world: 12.5 %
    d["obstacles"] = [{"shape": "box", "center_ned_m": [20.0, 20.0], "size_m": [20.0, 10.0], "rotation_deg": 90.0}]
    assert coverage(parse_scenario(d)) == pytest.approx(0.125, abs=0.005)


def test_error_object_fields(tmp_path: Path) -> None:
    f = tmp_path / "x.toml"
    f.write_text(_dump(_set(_base(), "fleet.count", -1)))
    with pytest.raises(ScenarioError) as info:
        load_scenario(f)
    assert info.value.path == "fleet.count"
    assert info.value.file == str(f)


def test_altitude_layers_shift_each_uavs_targets_and_reaching_uses_its_own_point() -> None:
    from flightsim.course import CourseProgress
    from flightsim.scenario import aim_points_ned_m, layer_offsets_m

    scn = load_scenario(ROOT / "scenarios" / "course3d.toml")
    assert scn.course.layer_spacing_m == 12.0 and scn.fleet.count == 6
    np.testing.assert_allclose(layer_offsets_m(scn), [-30.0, -18.0, -6.0, 6.0, 18.0, 30.0])  # NED down: UAV 0 highest
    aims = aim_points_ned_m(scn)
    cp0 = np.asarray(scn.course.checkpoints[0].pos_ned_m)
    np.testing.assert_allclose(aims[:, 0], cp0 + np.outer(layer_offsets_m(scn), [0.0, 0.0, 1.0]))
    course = CourseProgress(scn)
    np.testing.assert_allclose(course.target()[0], aims[:, 0])
    np.testing.assert_allclose(course.targets_ned_m, aims)
    # judged against each UAV's own point, not the centre: UAV 0 passes 35 m above and 20 m beside the
    # centre (40.3 m from it, 20.6 m from its own point 30 m up): reached; UAV 5 passes 35 m above the
    # centre (within 40 m of it, but 65 m from its own point 30 m down): not reached; UAV 2 (6 m up)
    # passes 39 m beside its point: reached; UAVs 1, 3 and 4 pass 41 m beside theirs: not reached
    start = np.tile(cp0 - [100.0, 0.0, 0.0], (6, 1))
    start[0] += [0.0, 20.0, -35.0]
    start[5] += [0.0, 0.0, -35.0]
    start[:, 2] += layer_offsets_m(scn) * np.isin(np.arange(6), [1, 2, 3, 4])
    start[[1, 3, 4], 1] += 41.0
    start[2, 1] += 39.0
    course.update(0.0, start)
    reached = course.update(1.0, start + [200.0, 0.0, 0.0])
    assert [r.uav for r in reached] == [0, 2]
    np.testing.assert_allclose(course.target()[0][0], aims[0, 1])
    np.testing.assert_allclose(course.target()[0][5], aims[5, 0])


def test_schema_reference_in_docs_is_current() -> None:
    from swarmcli.scenario_cmd import schema_markdown

    doc = (ROOT / "docs" / "scenarios.md").read_text()
    assert doc.endswith(schema_markdown()), (
        "docs/scenarios.md is stale: regenerate with swarm scenario schema --markdown"
    )


def test_every_field_is_documented() -> None:
    from pydantic import BaseModel

    import flightsim.scenario as sc

    models = [
        v for v in vars(sc).values() if isinstance(v, type) and issubclass(v, BaseModel) and v.__module__ == sc.__name__
    ]
    assert len(models) >= 15
    for m in models:
        for key, field in m.model_fields.items():
            assert field.description, f"{m.__name__}.{key} has no docstring"


def test_overrides_set_dotted_entries_with_toml_values() -> None:
    base = _base()
    out = apply_overrides(base, ["wind.turbulence_severity=4", "obstacles.0.radius_m = 20.5",
                                 "fleet.spawn.center_ned_m=[0.0, 0.0, -120.0]", "name=renamed"])  # fmt: skip
    assert out["wind"]["turbulence_severity"] == 4 and out["obstacles"][0]["radius_m"] == 20.5
    assert out["fleet"]["spawn"]["center_ned_m"] == [0.0, 0.0, -120.0] and out["name"] == "renamed"
    assert base["wind"]["turbulence_severity"] == 2 and base["obstacles"][0]["radius_m"] == 12.0  # a copy
    scn = load_scenario(ROOT / "scenarios" / "course3d.toml", ["wind.turbulence_severity=4"])
    assert scn.wind.turbulence_severity == 4
    # a table the file leaves out is created: a P2D map without [wind] gets one
    map1 = load_scenario(ROOT / "scenarios" / "p2d" / "map01_n6.toml", ["wind.turbulence_severity=3"])
    assert map1.wind.turbulence_severity == 3


@pytest.mark.parametrize(
    ("assignment", "text"),
    [
        ("wind.severity=4", "wind.severity: unknown key"),  # validation names a key the model lacks
        ("wind.turbulence_severity=\"four\"", "wind.turbulence_severity"),
        ("winds.turbulence_severity=4", "winds: unknown key"),
        ("obstacles.x.radius_m=3", "expected an index 0.."),
        ("name.first=3", "'name' is not a table"),
        ("=3", "expected KEY.PATH=VALUE"),
    ],
)
def test_bad_overrides_name_the_assignment(assignment: str, text: str) -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario(ROOT / "scenarios" / "course3d.toml", [assignment])
    assert text in str(info.value) and "course3d.toml" in str(info.value)
