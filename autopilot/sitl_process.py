"""The SITL as a subprocess: ``swarm sitl`` in its own interpreter (its own GIL), started and stopped.

``swarm fly`` (:func:`ground_station.flight.fly`) starts its SITL with :func:`start_sitl`; the tests,
examples and benchmarks use the same launcher (re-exported by :mod:`autopilot.testing`). The child
runs the ``swarmcli`` entry point by module name: a process boundary, not an import.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
"""The source tree holding autopilot/ (the child's working directory and first PYTHONPATH entry)."""

STOP_TIMEOUT_S = 10.0
"""Wall seconds a SITL gets to exit on SIGTERM before it is killed."""


def _die_with_parent() -> None:
    """In the child before exec (Linux): SIGTERM when the parent dies, so a ``swarm fly`` killed with
    SIGKILL does not leave its SITL running (it stops cleanly on SIGTERM). Elsewhere: nothing."""
    if sys.platform != "linux":
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def start_sitl(scenario: Path | None, count: int | None, port_offset: int, *extra: str) -> subprocess.Popen[str]:
    """``python -m swarmcli sitl`` as a subprocess (scenario None: none given, the empty world; count
    None: no --count); its output goes to a temporary file (a pipe that nobody reads would fill up
    and block the simulation), returned by :func:`stop_sitl`. It gets SIGTERM if this process dies
    (Linux), so a killed ``swarm fly`` leaves no SITL behind."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [sys.executable, "-m", "swarmcli", "sitl"]
    cmd += [] if scenario is None else [str(scenario)]
    cmd += [] if count is None else ["--count", str(count)]
    cmd += ["--port-offset", str(port_offset), *extra]
    log = tempfile.TemporaryFile(mode="w+")  # noqa: SIM115 - closed by stop_sitl
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT, text=True,
                            preexec_fn=_die_with_parent)  # fmt: skip
    proc._sitl_log = log  # type: ignore[attr-defined]
    return proc


def stop_sitl(proc: subprocess.Popen[str], timeout_s: float = STOP_TIMEOUT_S) -> str:
    """Stop a SITL started by :func:`start_sitl` (SIGTERM, then kill) and return its output.

    SIGTERM, not SIGINT: ``swarm sitl`` stops cleanly on both, but a process started from a background
    job of a non-interactive shell inherits SIGINT ignored (so CI scripts run with ``&`` would hang here).
    """
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    log = getattr(proc, "_sitl_log", None)
    if log is None:
        return ""
    log.seek(0)
    out = str(log.read())
    log.close()
    return out


__all__ = ["ROOT", "STOP_TIMEOUT_S", "start_sitl", "stop_sitl"]
