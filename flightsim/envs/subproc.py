"""Copies of a batched environment stepped in a worker process, so that a batched env's copies use two cores.

:class:`RemoteBatched` builds a batched env (any :class:`flightsim.envs.api.BatchedEnv` class and its
keyword arguments) in a ``spawn`` worker process and forwards ``reset`` and ``step`` to it over a
pipe, split into a send (``*_async``) and a :meth:`RemoteBatched.wait`, so the caller steps its
own copies while the worker steps these. The worker's copies are the same objects as in-process
ones (the same class, seeds and arguments): same-machine results are identical either way. A
failure inside the worker comes back as a :class:`WorkerError` naming the worker and the error.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flightsim.envs.api import BatchStep


class WorkerError(RuntimeError):
    """A worker process failed (its error, or it died)."""


def _serve(conn: Any, factory: Callable[..., Any], kwargs: dict[str, Any]) -> None:
    """The worker's loop: build the env, then answer ('reset', seed), ('step', actions), ('close', None)."""
    try:
        env = factory(**kwargs)
        conn.send(("ok", (env.num_envs, env.num_agents)))
    except Exception as exc:  # noqa: BLE001 - reported to the parent, which raises it
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    while True:
        try:
            cmd, arg = conn.recv()
        except EOFError:
            break
        if cmd == "close":
            env.close()
            conn.send(("ok", None))
            break
        try:
            out = env.reset(arg) if cmd == "reset" else env.step(arg)
            conn.send(("ok", out))
        except Exception as exc:  # noqa: BLE001 - as above
            conn.send(("error", f"{type(exc).__name__}: {exc}"))


class RemoteBatched:
    """A batched env living in a worker process (see the module docstring)."""

    def __init__(self, factory: Callable[..., Any], kwargs: dict[str, Any], name: str = "env worker") -> None:
        """factory(**kwargs) builds the env in the worker (both must pickle: a module-level class, plain
        values, dataclasses, pydantic models)."""
        self.name = name
        ctx = mp.get_context("spawn")  # no fork of a parent that may hold torch threads
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, factory, kwargs), name=name, daemon=True)
        self._proc.start()
        child.close()
        self.num_envs, self.num_agents = self._reply()

    def _reply(self) -> Any:
        try:
            status, value = self._conn.recv()
        except EOFError as exc:
            raise WorkerError(f"{self.name}: the worker process ended (exit code {self._proc.exitcode})") from exc
        if status != "ok":
            raise WorkerError(f"{self.name}: {value}")
        return value

    def reset_async(self, seed: int | None) -> None:
        self._conn.send(("reset", seed))

    def step_async(self, actions: NDArray[Any]) -> None:
        self._conn.send(("step", np.ascontiguousarray(actions)))

    def wait(self) -> Any:
        """The answer to the last reset_async (obs) or step_async (a BatchStep)."""
        return self._reply()

    def reset(self, seed: int | None = None) -> NDArray[np.float32]:
        self.reset_async(seed)
        return self.wait()  # type: ignore[no-any-return]

    def step(self, actions: NDArray[Any]) -> BatchStep:
        self.step_async(actions)
        return self.wait()  # type: ignore[no-any-return]

    def close(self) -> None:
        """Stop the worker (it closes its env first); safe to call twice."""
        if self._proc.is_alive():
            try:
                self._conn.send(("close", None))
                self._conn.recv()
            except (EOFError, BrokenPipeError, OSError):
                pass
            self._proc.join(timeout=10)
        if self._proc.is_alive():
            self._proc.terminate()
        self._conn.close()


def split(num_envs: int, workers: int) -> list[tuple[int, int]]:
    """(start, count) of each of ``workers`` groups of ``num_envs`` copies, as even as possible, the first largest."""
    if not 1 <= workers <= num_envs:
        raise ValueError(f"workers must be in 1..num_envs ({num_envs}), got {workers}")
    base, extra = divmod(num_envs, workers)
    out, start = [], 0
    for g in range(workers):
        k = base + (1 if g < extra else 0)
        out.append((start, k))
        start += k
    return out


__all__ = ["RemoteBatched", "WorkerError", "split"]
