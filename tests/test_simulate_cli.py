"""swarm simulate end to end on a short flight, and its bad-input handling."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from flightsim import properties as P
from flightsim.aircraft import AircraftError
from flightsim.scenario import load_scenario
from flightsim.swarm import Swarm
from swarmcli.main import main

ROOT = Path(__file__).resolve().parents[1]
COURSE = ROOT / "scenarios" / "course3d.toml"


def test_simulate_writes_a_run_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert main(["simulate", str(COURSE), "--count", "2", "--max-time", "8", "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert f"report: {out / 'report.md'}" in printed
    for name in ("report.md", "metrics.json", "metrics.csv", "course.png", "trajectories.npz", "scenario.toml"):
        assert (out / name).stat().st_size > 0, name
    m = json.loads((out / "metrics.json").read_text())
    assert m["sim_time_s"] == pytest.approx(8.0)
    assert len(m["metrics"]["uavs"]) == 2
    tr = np.load(out / "trajectories.npz")
    assert tr["pos_ned_m"].shape == (81, 2, 3)
    # 8 s at 21-23 m/s (the propeller spins up from rest): 160-190 m, and TDC says the same
    flown = np.linalg.norm(np.diff(tr["pos_ned_m"], axis=0), axis=2).sum(axis=0)
    assert np.all((flown > 160) & (flown < 190))
    np.testing.assert_allclose([u["tdc_m"] for u in m["metrics"]["uavs"]], flown, rtol=1e-9)


@pytest.mark.parametrize(
    ("argv", "text"),
    [
        (["simulate", "nope.toml"], "nope.toml: no such file"),
        (["simulate", str(COURSE), "--count", "9"], "--count: expected 1..6"),
        (["simulate", str(COURSE), "--max-time", "-1"], "--max-time: expected a positive number"),
        (["simulate", str(COURSE), "--count", "x"], "argument --count: invalid int value"),
    ],
)
def test_simulate_bad_input(argv: list[str], text: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) if "invalid int" in text else _nothing():
        code = main(argv)
        assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and text in err[0], err


class _nothing:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> bool:
        return False


def test_nan_in_flight_is_caught_and_names_the_uav() -> None:
    sw = Swarm(load_scenario(COURSE), count=3)
    sw.step()
    sw.aircraft[1].fdm[P.ATMO_WIND_NORTH_FPS] = float("nan")
    with pytest.raises(AircraftError, match="UAV 'uav1'"):
        sw.step()
