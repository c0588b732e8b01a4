"""The comparison study's execution: units run resumably in-process, on a process pool or on Ray.

result.json is written last and atomically, so an interrupted study resumes by rerunning, which
skips every finished unit (:func:`experiments.study.planning.is_done`). Units run in worker
processes (``concurrent.futures``) or Ray tasks and return their files as bytes, which the driver
writes: workers need no shared disk.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from experiments.study.planning import EVAL_SEED_BASE, RESULT, Unit, is_done
from experiments.study.schema import BASELINES, SOURCE_ROOT, StudyError

# --- running one unit (in a worker) ----------------------------------------------------------------


def run_unit(unit_dict: dict[str, Any], inputs: dict[str, bytes]) -> dict[str, bytes]:
    """Do one unit in a scratch folder; returns its output files {name: bytes}, result.json among them.

    Train: train + export; files policy.onnx, policy.onnx.json, metrics.csv (the training log),
    run.json, result.json. Eval: inputs hold policy.onnx and policy.onnx.json (none for a baseline,
    flown by name: ``evaluate(..., "scripted", ...)``); files trajectories.npz and result.json (the
    metrics of every episode, see :func:`experiments.evaluation.metrics_document`).
    """
    unit = Unit.from_dict(unit_dict)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="swarm-cell-") as tmp:
        work = Path(tmp)
        if unit.kind == "train":
            files, result = _run_train(unit, work)
        else:
            files, result = _run_eval(unit, work, inputs)
    result.update({"unit": unit.as_dict(), "key": unit.key, "wall_s": time.perf_counter() - t0})
    files[RESULT] = json.dumps(result, indent=1, default=float).encode()
    return files


def _run_train(unit: Unit, work: Path) -> tuple[dict[str, bytes], dict[str, Any]]:
    from policies.export import export_run
    from policies.train import TrainSpec, train

    run_dir = work / "run"
    o = unit.options
    evals = max(int(o.get("train_evals", 10)), 1)
    summary = train(
        TrainSpec(
            env=unit.env,
            algo=unit.algo,
            steps=unit.steps,
            out=run_dir,
            seed=unit.seed,
            scenario=str(unit.scenario_path()) if unit.scenario else None,  # procedural worlds: none
            overrides=dict(o.get("overrides", {})),
            env_options=dict(o.get("env", {})),
            eval_every=max(unit.steps // evals, 1),
            eval_episodes=int(o.get("train_eval_episodes", 2)),
            checkpoint_every=unit.steps,  # one checkpoint, at the end: the cell is the unit of resume
            log_every=max(unit.steps // 50, 1),
            tensorboard=False,
            progress=False,
            # with train_worlds = "scenario" the study's train units fly the paper's protocol (train on
            # map 1), a test map; "procedural" trains on drawn worlds (no scenario)
            allow_test_map=True,
        )
    )
    onnx = run_dir / "policy.onnx"
    sidecar = export_run(run_dir, onnx)
    sidecar["run_dir"] = unit.key  # the scratch folder is gone; name the unit instead
    files = {
        "policy.onnx": onnx.read_bytes(),
        "policy.onnx.json": (json.dumps(sidecar, indent=2) + "\n").encode(),
        "metrics.csv": (run_dir / "metrics.csv").read_bytes(),
        "run.json": (run_dir / "run.json").read_bytes(),
    }
    summary.pop("run_dir", None)
    return files, {"kind": "train", "summary": summary}


def _run_eval(unit: Unit, work: Path, inputs: dict[str, bytes]) -> tuple[dict[str, bytes], dict[str, Any]]:
    import io

    import numpy as np

    from deploy.onnx_policy import load_policy
    from experiments.evaluation import evaluate, metrics_document, trajectory_arrays

    policy: Any
    if unit.algo in BASELINES:
        policy, sidecar = unit.algo, {"baseline": unit.algo}
    else:
        (work / "policy.onnx").write_bytes(inputs["policy.onnx"])
        (work / "policy.onnx.json").write_bytes(inputs["policy.onnx.json"])
        policy = load_policy(work / "policy.onnx")
        sidecar = {k: policy.meta.get(k) for k in ("algo", "env", "run_dir", "seed", "scenario", "env_options")}
    env_opts = dict(unit.options.get("env", {}))
    ev = evaluate(
        unit.env,
        unit.scenario_path(),
        policy,
        unit.episodes,
        EVAL_SEED_BASE + 1000 * unit.seed,
        count=env_opts.get("count"),
        max_steps=env_opts.get("max_steps"),
        episode_limit_s=env_opts.get("episode_limit_s"),
        policy_name=unit.algo,
    )
    buf = io.BytesIO()
    np.savez_compressed(buf, **trajectory_arrays(ev, rays=False))  # type: ignore[arg-type]
    doc = metrics_document(ev, {"policy_sidecar": sidecar})
    return {"trajectories.npz": buf.getvalue()}, {"kind": "eval", "metrics": doc}


# --- running the study ----------------------------------------------------------------------------


class _Inline:
    """Runs units in this process, one at a time (``--workers 1``; no start-up cost)."""

    def __init__(self) -> None:
        self._queue: dict[int, tuple[dict[str, Any], dict[str, bytes]]] = {}
        self._n = 0

    def submit(self, unit: dict[str, Any], inputs: dict[str, bytes]) -> int:
        self._n += 1
        self._queue[self._n] = (unit, inputs)
        return self._n

    def wait_one(self, handles: list[Any]) -> tuple[Any, Any]:
        h = handles[0]
        unit, inputs = self._queue.pop(h)
        try:
            return h, run_unit(unit, inputs)
        except Exception as exc:  # noqa: BLE001 - a failed unit is recorded, the study goes on
            return h, exc

    def close(self) -> None:
        self._queue.clear()


class _Pool:
    """A local process pool (spawned processes: torch and forked threads do not mix)."""

    def __init__(self, workers: int) -> None:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self.pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))

    def submit(self, unit: dict[str, Any], inputs: dict[str, bytes]) -> Any:
        return self.pool.submit(run_unit, unit, inputs)

    def wait_one(self, handles: list[Any]) -> tuple[Any, Any]:
        from concurrent.futures import FIRST_COMPLETED, wait

        done, _ = wait(handles, return_when=FIRST_COMPLETED)
        h = next(iter(done))
        exc = h.exception()
        return h, exc if exc is not None else h.result()

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


class _Ray:
    """Ray tasks on the cluster at ``address`` (one CPU each); imported only here."""

    def __init__(self, address: str) -> None:
        try:
            import ray
        except ImportError:
            raise StudyError("--ray: Ray is not installed (pip install 'uavswarm[ray]')") from None
        self.ray = ray
        # workers import this source tree: put it on their path (a cluster with the package installed
        # ignores it)
        env = {"PYTHONPATH": os.pathsep.join([str(SOURCE_ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
        try:
            ray.init(address=address, runtime_env={"env_vars": env}, log_to_driver=False, logging_level=logging.ERROR)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise StudyError(
                f"--ray {address}: cannot connect to the Ray cluster ({str(exc).splitlines()[0][:160]})"
            ) from None
        self.remote = ray.remote(num_cpus=1, max_retries=0)(run_unit)

    def submit(self, unit: dict[str, Any], inputs: dict[str, bytes]) -> Any:
        return self.remote.remote(unit, inputs)

    def wait_one(self, handles: list[Any]) -> tuple[Any, Any]:
        ready, _ = self.ray.wait(handles, num_returns=1)
        h = ready[0]
        try:
            return h, self.ray.get(h)
        except Exception as exc:  # noqa: BLE001 - RayTaskError wraps the unit's exception
            return h, exc

    def close(self) -> None:
        self.ray.shutdown()


@dataclass
class StudyRun:
    """What :func:`run_study` did."""

    total: int
    skipped: int
    """Units already done before this run."""
    ran: int
    failed: dict[str, str]
    """Unit key -> one-line reason."""
    wall_s: float


def _write_atomic(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _inputs(out: Path, unit: Unit) -> dict[str, bytes]:
    if unit.kind == "train" or not (unit.policy_file or unit.depends):  # a baseline flies no policy file
        return {}
    src = Path(unit.policy_file) if unit.policy_file else out / unit.depends / "policy.onnx"
    side = src.with_name(src.name + ".json")
    return {"policy.onnx": src.read_bytes(), "policy.onnx.json": side.read_bytes()}


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[-1] if text else ''}"[:300]


def run_study(
    units: list[Unit],
    out: Path,
    workers: int = 0,
    ray_address: str | None = None,
    progress: bool = True,
    desc: str = "study",
    on_done: Callable[[Unit], None] | None = None,
    runner: Callable[..., Any] | None = None,
) -> StudyRun:
    """Run every unit not done yet (see :func:`is_done`); eval units start once their training is done.

    workers: processes of the local pool (0: one per CPU; 1: in this process). ray_address: run on
    the Ray cluster there instead. Progress: one tqdm bar over all units (done of total, ETA).
    A unit that fails is recorded in ``<unit>/error.txt`` and its dependents are skipped; the study
    goes on. runner: replaces the backend (tests), an object with submit / wait_one / close.
    """
    from tqdm import tqdm

    t0 = time.perf_counter()
    done = {u.key for u in units if is_done(out, u)}
    todo = [u for u in units if u.key not in done]
    skipped = len(units) - len(todo)
    failed: dict[str, str] = {}
    n_train = sum(u.kind == "train" for u in units)
    counts = {"train": sum(u.kind == "train" and u.key in done for u in units), "eval": 0}
    counts["eval"] = skipped - counts["train"]
    if not todo:
        return StudyRun(len(units), skipped, 0, failed, time.perf_counter() - t0)
    if runner is not None:
        backend: Any = runner
    elif ray_address:
        backend = _Ray(ray_address)
    else:
        w = workers or os.cpu_count() or 1
        backend = _Inline() if w == 1 else _Pool(min(w, len(todo)))
    bar = tqdm(
        total=len(units), initial=skipped, unit="cell", desc=desc, file=sys.stderr, disable=not progress, smoothing=0.1
    )

    def postfix() -> None:
        bar.set_postfix_str(
            f"train {counts['train']}/{n_train}, eval {counts['eval']}/{len(units) - n_train}, failed {len(failed)}",
            refresh=False,
        )

    postfix()
    waiting = list(todo)
    in_flight: dict[Any, Unit] = {}
    ran = 0
    try:
        while waiting or in_flight:
            still = []
            for u in waiting:
                if u.depends and u.depends in failed:
                    failed[u.key] = f"skipped: {u.depends} failed"
                    bar.update(1)
                elif not u.depends or u.depends in done:
                    try:
                        in_flight[backend.submit(u.as_dict(), _inputs(out, u))] = u
                    except OSError as exc:  # the policy to fly is unreadable
                        failed[u.key] = _one_line(exc)
                        bar.update(1)
                else:
                    still.append(u)
            waiting = still
            if not in_flight:
                break
            handle, result = backend.wait_one(list(in_flight))
            u = in_flight.pop(handle)
            ran += 1
            folder = out / u.key
            if isinstance(result, BaseException):
                failed[u.key] = _one_line(result)
                _write_atomic(folder / "error.txt", (failed[u.key] + "\n").encode())
            else:
                for name, data in result.items():
                    if name != RESULT:
                        _write_atomic(folder / name, data)
                _write_atomic(folder / RESULT, result[RESULT])  # last: marks the unit done
                (folder / "error.txt").unlink(missing_ok=True)
                done.add(u.key)
                counts[u.kind] += 1
                if on_done is not None:
                    on_done(u)
            bar.update(1)
            postfix()
        for u in waiting:  # dependencies that never finished
            failed.setdefault(u.key, f"skipped: {u.depends} did not finish")
    finally:
        bar.close()
        backend.close()
    return StudyRun(len(units), skipped, ran, failed, time.perf_counter() - t0)


def load_results(out: Path, units: Iterable[Unit]) -> dict[str, dict[str, Any]]:
    """result.json of every finished unit, by key."""
    res = {}
    for u in units:
        p = out / u.key / RESULT
        if p.is_file():
            res[u.key] = json.loads(p.read_text())
    return res
