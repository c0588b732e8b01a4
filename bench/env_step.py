"""Benchmark: agent-steps/s of the batched RL environments against VMAS's navigation scenario.

One JSON line per case on stdout. An agent-step is one agent's transition: a batched step of B
copies of an N-agent swarm is B * N agent-steps. The cases:

* ``p2d``: ``flightsim.envs.make_batched("p2d", scenario=S, num_envs=B)`` for each scenario S of
  ``--p2d-scenarios`` (default scenarios/p2d/map01_n6.toml: 6 UAVs) and each B of ``--batch-sizes``
  (default 1 16 64 256); actions (B, N, 1).
* ``course3d``: ``make_batched("course3d", num_envs=B, count=N, workers=W)``, JSBSim aircraft over the
  shipped course, N in ``--course3d-counts`` (default 6, the shipped fleet and the most it takes), B in
  ``--course3d-envs`` (default 1 4), W in ``--course3d-workers`` (default 1 2, where W <= B): the copies
  are stepped one after another in each of W processes, the processes at the same time
  (:mod:`flightsim.envs.subproc`); actions (B, N, 2).

Actions are uniform in [-1, 1], drawn before the timing (a pool of 16 batches, cycled). Copies
whose agents have all ended reset inside ``step`` (the batched API's auto-reset), so resets are
timed; with random actions P2D's UAVs crash within tens of steps, so it resets often.

The baseline, measured in the same run for every case with the same N agents and B copies: VMAS
(``vmas``, its PyTorch simulator on the CPU) "navigation" scenario: N disc agents with 12 lidar
rays each, holonomic 2D dynamics with collisions, continuous actions (B, 2) per agent drawn the
same way, ``max_steps`` the case's episode limit (steps), ended copies reset with ``reset_at``
(VMAS does not reset by itself). ``--baseline numpy`` measures instead the floor of any N-agent
env: N unicycle point masses per copy (position, heading; obs (B, N, 4)) stepped with numpy
arrays, no sensing and no collisions. One thread on both sides (torch and numpy's BLAS), as
bench/train_throughput.py. The two sides run in alternating chunks (ours, baseline, baseline,
ours, ...) of about ``--seconds / --slices`` wall seconds each until each side has spent
``--seconds``, so both see the same machine load even when it drifts.

Keys of a line: env, scenario, agents (N), num_envs (B), episode_steps, steps (our batched steps
timed), agent_steps_per_s, resets (copies that reset in the timed steps), baseline,
baseline_steps, baseline_agent_steps_per_s, ratio_over_baseline (ours / baseline: above 1, ours is
faster), seconds (wall seconds of our side), baseline_seconds.

Usage: ``python bench/env_step.py [--seconds S] [--batch-sizes B ...] [--baseline vmas|numpy]``;
``--quick`` is the smallest run (tests/test_bench.py: 0.05 s per side, P2D B = 1 and 4, Course3D B = 2 in
one and in two processes).
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Any, Protocol

# one thread for numpy's BLAS too, before numpy loads it (torch's is set in main)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from _cli import Parser, emit, non_negative_int, note, positive_float, positive_int  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

POOL = 16
"""Action batches drawn before the timing, cycled through."""

FULL: dict[str, Any] = {
    "seconds": 3.0, "batch_sizes": [1, 16, 64, 256], "course3d_counts": [6], "course3d_envs": [1, 4],
    "course3d_workers": [1, 2], "slices": 10, "warmup": 5,
}  # fmt: skip
QUICK: dict[str, Any] = {
    "seconds": 0.05, "batch_sizes": [1, 4], "course3d_counts": [6], "course3d_envs": [2], "course3d_workers": [1, 2],
    "slices": 2, "warmup": 1,
}  # fmt: skip


class Side(Protocol):
    """One side of a case: ``run(k)`` takes k batched steps and returns the wall seconds they took."""

    num_envs: int
    num_agents: int

    def run(self, k: int) -> float: ...


class Ours:
    """A flightsim batched env (:class:`flightsim.envs.api.BatchedEnv`) with random actions."""

    def __init__(self, env: Any, seed: int = 0) -> None:
        self.env = env
        self.num_envs, self.num_agents = env.num_envs, env.num_agents
        rng = np.random.default_rng(seed)
        shape = (POOL, env.num_envs, env.num_agents, env.spec.act_dim)
        self.actions = rng.uniform(-1.0, 1.0, shape).astype(np.float32)
        self.k = 0
        self.resets = 0
        env.reset(seed=seed)

    def run(self, k: int) -> float:
        t = time.perf_counter()
        for _ in range(k):
            st = self.env.step(self.actions[self.k % POOL])
            self.resets += int(np.count_nonzero(st.info["reset"]))
            self.k += 1
        return time.perf_counter() - t


class Vmas:
    """VMAS's navigation scenario: ``num_agents`` agents in each of ``num_envs`` copies, on the CPU."""

    name = "vmas.navigation"

    def __init__(self, num_envs: int, num_agents: int, max_steps: int, seed: int = 0) -> None:
        import torch
        import vmas

        self.num_envs, self.num_agents = num_envs, num_agents
        self.env = vmas.make_env(
            "navigation", num_envs=num_envs, device="cpu", continuous_actions=True, max_steps=max_steps,
            seed=seed, n_agents=num_agents,
        )  # fmt: skip
        gen = torch.Generator().manual_seed(seed)
        self.actions = []
        for _ in range(POOL):
            batch = []
            for space in self.env.action_space:  # one Box per agent
                low = torch.as_tensor(space.low, dtype=torch.float32)
                high = torch.as_tensor(space.high, dtype=torch.float32)
                batch.append(low + (high - low) * torch.rand((num_envs, *space.shape), generator=gen))
            self.actions.append(batch)
        self.k = 0

    def run(self, k: int) -> float:
        t = time.perf_counter()
        for _ in range(k):
            _, _, dones, _ = self.env.step(self.actions[self.k % POOL])
            if bool(dones.any()):
                for i in dones.nonzero().flatten().tolist():
                    self.env.reset_at(i)
            self.k += 1
        return time.perf_counter() - t


class PointMasses:
    """The floor: N unicycle point masses per copy, numpy arrays (B, N, ...), no sensing.

    Per step: heading += action * 0.5 rad/s * dt, position += 20 m/s * dt * (cos, sin) heading, obs
    (B, N, 4) = goal - position (m) and (cos, sin) heading; a copy resets after ``max_steps`` steps."""

    name = "numpy.point_masses"

    def __init__(self, num_envs: int, num_agents: int, max_steps: int, seed: int = 0) -> None:
        self.num_envs, self.num_agents, self.max_steps = num_envs, num_agents, max_steps
        self.rng = np.random.default_rng(seed)
        self.actions = self.rng.uniform(-1.0, 1.0, (POOL, num_envs, num_agents, 1)).astype(np.float32)
        self.goal = np.array([1000.0, 0.0])
        self.pos = np.zeros((num_envs, num_agents, 2))
        self.heading = np.zeros((num_envs, num_agents))
        self.t = np.zeros(num_envs, dtype=np.int64)
        self.reset(np.arange(num_envs))
        self.k = 0

    def reset(self, idx: np.ndarray) -> None:
        self.pos[idx] = self.rng.uniform(-100.0, 100.0, (len(idx), self.num_agents, 2))
        self.heading[idx] = self.rng.uniform(-np.pi, np.pi, (len(idx), self.num_agents))
        self.t[idx] = 0

    def step(self, a: np.ndarray, dt: float = 0.1) -> np.ndarray:
        self.heading += a[..., 0].astype(np.float64) * 0.5 * dt
        c, s = np.cos(self.heading), np.sin(self.heading)
        self.pos += 20.0 * dt * np.stack([c, s], axis=-1)
        self.t += 1
        done = np.flatnonzero(self.t >= self.max_steps)
        if done.size:
            self.reset(done)
        return np.concatenate([self.goal - self.pos, np.stack([c, s], axis=-1)], axis=-1).astype(np.float32)

    def run(self, k: int) -> float:
        t = time.perf_counter()
        for _ in range(k):
            self.step(self.actions[self.k % POOL])
            self.k += 1
        return time.perf_counter() - t


def race(ours: Side, base: Side, seconds: float, slices: int) -> tuple[int, float, int, float]:
    """Alternate chunks (ours, base, base, ours, ...) of about ``seconds / slices`` wall seconds each
    (each side's chunk, in batched steps, re-sized from its last one) until each side has spent
    ``seconds``; returns (our steps, our seconds, baseline steps, baseline seconds)."""
    sides = (ours, base)
    spent = [0.0, 0.0]
    steps = [0, 0]
    chunk = [1, 1]
    target = seconds / slices
    r = 0
    while min(spent) < seconds:
        for i in (0, 1) if r % 2 == 0 else (1, 0):
            if spent[i] >= seconds:
                continue
            dt = sides[i].run(chunk[i])
            spent[i] += dt
            steps[i] += chunk[i]
            chunk[i] = max(1, min(4 * chunk[i], round(chunk[i] * target / max(dt, 1e-9))))
        r += 1
    return steps[0], spent[0], steps[1], spent[1]


def measure(name: str, env: Any, scenario: str, max_steps: int, baseline: str, args: Any) -> dict[str, Any]:
    """One case: our env against the baseline of the same N and B, one JSON-ready dict."""
    ours = Ours(env)
    cls = Vmas if baseline == "vmas" else PointMasses
    base = cls(env.num_envs, env.num_agents, max_steps)
    if args.warmup:  # first calls: numba-compiled ray casts, torch's first dispatch
        ours.run(args.warmup)
        base.run(args.warmup)
    ours.resets = 0
    n_a, t_a, n_b, t_b = race(ours, base, args.seconds, args.slices)
    per = env.num_envs * env.num_agents
    rate, rate_b = n_a * per / t_a, n_b * per / t_b
    env.close()
    return {
        "env": name, "scenario": scenario, "agents": env.num_agents, "num_envs": env.num_envs,
        "episode_steps": max_steps, "steps": n_a, "agent_steps_per_s": round(rate, 1), "resets": ours.resets,
        "baseline": cls.name, "baseline_steps": n_b, "baseline_agent_steps_per_s": round(rate_b, 1),
        "ratio_over_baseline": round(rate / rate_b, 3), "seconds": round(t_a, 3), "baseline_seconds": round(t_b, 3),
    }  # fmt: skip


def main() -> int:
    ap = Parser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="the smallest run (the quick test's): 0.05 s, B = 1 and 4")
    ap.add_argument("--seconds", type=positive_float, help="wall seconds per side per case (default 3)")
    ap.add_argument("--batch-sizes", type=positive_int, nargs="+", help="P2D copies B (default 1 16 64 256)")
    ap.add_argument(
        "--p2d-scenarios", nargs="+", default=["scenarios/p2d/map01_n6.toml"],
        help="P2D scenario files (default: map01_n6, 6 UAVs)",
    )  # fmt: skip
    ap.add_argument("--course3d-counts", type=non_negative_int, nargs="+", help="Course3D UAVs (default 6; 0: skip)")
    ap.add_argument("--course3d-envs", type=positive_int, nargs="+", help="Course3D copies B (default 1 4)")
    ap.add_argument("--course3d-workers", type=positive_int, nargs="+",
                    help="Course3D processes W stepping the copies (default 1 2; W > B skipped)")  # fmt: skip
    ap.add_argument("--slices", type=positive_int, help="alternating chunks per side per case (default 10)")
    ap.add_argument("--warmup", type=non_negative_int, help="untimed batched steps per side first (default 5)")
    ap.add_argument("--baseline", choices=["vmas", "numpy"], default="vmas", help="what the ratio is against")
    args = ap.parse_args()
    for key, value in (QUICK if args.quick else FULL).items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    scenarios = []
    for s in args.p2d_scenarios:
        path = Path(s).resolve() if Path(s).is_file() else ROOT / s
        if not path.is_file():
            ap.error(f"argument --p2d-scenarios: no such file {s!r}")
        scenarios.append(path)
    from flightsim.scenario import load_scenario

    fleet = load_scenario(ROOT / "scenarios" / "course3d.toml").fleet.count
    if max(args.course3d_counts) > fleet:
        ap.error(f"argument --course3d-counts: the shipped course flies at most {fleet} UAVs, "
                 f"got {max(args.course3d_counts)}")  # fmt: skip
    if args.baseline == "vmas":
        try:
            import torch
            import vmas  # noqa: F401
        except ImportError:
            print("env_step.py: error: vmas is not installed (pip install -e '.[dev]'), or use --baseline numpy",
                  file=sys.stderr)  # fmt: skip
            return 1
        torch.set_num_threads(1)

    from flightsim import envs

    for path in scenarios:
        shown = str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)
        for b in args.batch_sizes:
            note(f"p2d: {shown} x {b} copies")
            env = envs.make_batched("p2d", scenario=path, num_envs=b)
            emit(measure("p2d", env, shown, int(env.map.max_steps), args.baseline, args))
    for n in args.course3d_counts:
        if n == 0:
            continue
        for b in args.course3d_envs:
            for w in (w for w in args.course3d_workers if w <= b):
                note(f"course3d: {n} UAVs x {b} copies in {w} process(es)")
                env = envs.make_batched("course3d", num_envs=b, count=n, workers=w)
                line = measure("course3d", env, "scenarios/course3d.toml", int(env.cores[0].max_steps), args.baseline,
                               args)  # fmt: skip
                emit({**line, "workers": w})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
