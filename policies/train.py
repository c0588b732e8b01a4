"""The training loop shared by every algorithm: env construction, logging, evaluation, checkpoints, resume.

``train(TrainSpec)`` runs one training job into a run folder holding:

* ``config.toml`` -- the resolved algorithm config and a ``[run]`` table (env, algo, seed, ...);
* ``run.json`` -- the same plus the env's SpaceSpec (what ``swarm export`` reads);
* ``metrics.csv`` and ``tb/`` -- logs (train/..., eval/..., loss/...);
* ``checkpoint.pt`` -- everything needed to resume, rewritten atomically (temp file + os.replace);
* ``best.pt`` -- the weights of the best periodic evaluation so far (highest eval/success_rate, then
  eval/return; for swarm envs success is the share of agents that reached their goal), as
  Stable-Baselines3's EvalCallback keeps ``best_model``; ``swarm export --checkpoint best`` takes it.

Crash safety: a run killed at any point (``kill -9`` included) resumes from its last checkpoint with
``--resume`` and ends bit-identical to a run that was never interrupted (tests/test_crash_safety.py):
checkpoints are replaced atomically, the CSV log is flushed per row and cut back to the checkpoint's step
on resume (a half-written last row is dropped), and a killed save's temp file is removed.

Determinism: the same seed on CPU gives the same weights (one torch thread; every random draw
comes from generators seeded from ``seed`` and saved in checkpoints). Resume is exact when the
environment can be pickled into the checkpoint (Gymnasium and the toy envs can); otherwise the
env is reset on resume and the run continues from the checkpoint's weights, buffers and counters.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pickle
import signal
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from threadpoolctl import threadpool_limits

from flightsim.envs.api import SpaceSpec
from flightsim.episode import HIT_UAV_CODE
from policies.base import algo_module, from_env_actions
from policies.buffers import copies_reset, true_next_obs
from policies.config import load_config, to_toml

CHECKPOINT = "checkpoint.pt"
BEST = "best.pt"
EVALS = "evals"
"""Folder of the actor's weights at every periodic evaluation (``step_<N>.pt``, as best.pt), for
choosing a checkpoint afterwards (:mod:`policies.checkpoint_select`), as SB3's CheckpointCallback keeps them."""
CHECKPOINT_FORMAT = "swarm-checkpoint/1"
SWARM_ENVS = ("p2d", "course3d")


class TrainError(Exception):
    """Bad input found by the training code (the CLI prints it as one line)."""


def make_env(env: str, num_envs: int, scenario: str | None = None, options: dict[str, Any] | None = None) -> Any:
    """A BatchedEnv: 'p2d'/'course3d' (need a scenario), 'gym:<id>' or a toy env ('toy:bandit', ...)."""
    options = dict(options or {})
    if env.startswith("gym:"):
        import gymnasium as gym

        from policies.gym_adapter import GymBatched

        try:
            return GymBatched(env[4:], num_envs, **options)
        except gym.error.Error as exc:
            raise TrainError(f"--env {env}: {exc}") from None
        except ValueError as exc:
            raise TrainError(str(exc)) from None
    if env.startswith("toy:"):
        from policies.toy_envs import make_toy

        try:
            return make_toy(env, num_envs, **options)
        except ValueError as exc:
            raise TrainError(str(exc)) from None
    if env in SWARM_ENVS:
        from flightsim import envs

        procedural = options.get("worlds") == "procedural"
        # P2D draws whole worlds; Course3D draws the course and takes the rest (fleet, sensors,
        # timing) from --scenario, its template
        if procedural and env == "p2d" and scenario is not None:
            raise TrainError("procedural worlds are drawn every episode: pass no --scenario")
        if scenario is None and not (procedural and env == "p2d"):
            alt = " (or --worlds procedural)" if env == "p2d" else ""
            why = " (the template of the procedural courses: fleet, sensors, timing)" if procedural else ""
            raise TrainError(f"--env {env} needs --scenario FILE{alt}{why}")
        if scenario is not None and not Path(scenario).is_file():
            raise TrainError(f"scenario file not found: {scenario}")
        try:
            return envs.make_batched(env, scenario=scenario, num_envs=num_envs, **options)
        except ModuleNotFoundError as exc:
            raise TrainError(f"environment {env!r} is not available in this checkout ({exc})") from None
        except (ValueError, TypeError) as exc:
            raise TrainError(f"--env {env}: {exc}") from None
    raise TrainError(
        f"unknown environment {env!r}; expected one of: {', '.join(SWARM_ENVS)}, gym:<Gymnasium id>, "
        "toy:bandit, toy:bandit-discrete, toy:signal"
    )


@dataclass
class TrainSpec:
    """One training job."""

    env: str
    """'p2d', 'course3d', 'gym:<id>' or 'toy:<name>'."""
    algo: str
    """'ddpg', 'sac', 'ppo', 'trpo' or 'maddpg'."""
    steps: int
    """Total env steps (summed over copies, as SB3 counts them)."""
    out: Path
    """Run folder."""
    seed: int = 0
    scenario: str | None = None
    overrides: dict[str, Any] = field(default_factory=dict)
    """Config fields set on the command line (``--set key=value``)."""
    env_options: dict[str, Any] = field(default_factory=dict)
    """Extra keyword arguments for the env constructor."""
    eval_every: int = 0
    """Env steps between evaluations (0: ten per run; on resume, the run's)."""
    eval_episodes: int = 0
    """Episodes per evaluation (0: 5; on resume, the run's)."""
    checkpoint_every: int = 0
    """Env steps between checkpoints (0: ten per run; on resume, the run's); one is always written at the end."""
    log_every: int = 1000
    """Env steps between train/ log rows."""
    tensorboard: bool = True
    progress: bool = True
    threads: int = 1
    """torch intra-op threads (1 by default: reproducible and fair on shared machines)."""
    resume: bool = False
    allow_test_map: bool = False
    """Train on a P2D test map (the paper's ten, the held-out ones) anyway; refused otherwise."""
    keep_evals: bool = True
    """Keep the actor's weights of every periodic evaluation in ``evals/step_<N>.pt`` (a few hundred kB each)."""


def check_not_test_map(env: str, scenario: str | None) -> None:
    """TrainError when ``scenario`` is a P2D test map (known by its occupancy, whatever the file is called)."""
    if env != "p2d" or scenario is None or not Path(scenario).is_file():
        return
    from flightsim.envs.p2d_worlds import test_map_name
    from flightsim.scenario import ScenarioError, load_scenario

    try:
        scn = load_scenario(scenario)
    except ScenarioError:
        return  # the environment reports it
    if scn.world.grid is None:
        return
    name = test_map_name(scn.world.grid.occupancy())
    if name is not None:
        raise TrainError(
            f"--scenario {scenario} is {name}, a test map (policies are judged on it): train with "
            "--worlds procedural, or pass --allow-test-map to train on it anyway"
        )


def _spec_dict(spec: SpaceSpec) -> dict[str, Any]:
    d = dataclasses.asdict(spec)
    d["obs_names"], d["act_names"] = list(spec.obs_names), list(spec.act_names)
    return d


# outcome codes shared by P2D and Course3D (info["outcome"] of copies that reset)
OUTCOME_GOAL, OUTCOME_COLLISION = 1, 2


def _flew(info: dict[str, Any], i: Any, n: int) -> Any:
    """(N,) the agents of copy i that were in the episode that just ended: outcome 0 never flew
    (UAVs beyond a procedural P2D world's swarm size); all of them for envs without outcomes."""
    if "outcome" not in info:
        return np.ones(n, dtype=bool)
    return np.asarray(info["outcome"][i]) > 0


def evaluate(agent: Any, env: Any, episodes: int, seed: int) -> dict[str, float]:
    """Deterministic actions of ``agent`` for ``episodes`` episodes: :func:`evaluate_policy` of its actor."""
    actor = agent.export_module()

    def act(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return np.asarray(actor(torch.from_numpy(obs)).numpy())

    return evaluate_policy(act, agent.spec, env, episodes, seed)


def evaluate_policy(act: Any, spec: SpaceSpec, env: Any, episodes: int, seed: int) -> dict[str, float]:
    """Run ``act`` for ``episodes`` episodes (copies that reset) of a BatchedEnv; mean return per agent.

    act: (B*N, obs_dim) float32 observations -> (B*N, act_dim) actions as the actor gives them
    (continuous in [-1, 1]; discrete as indices). Any policy can be scored this way (ours, or a
    peer library's, as bench/time_to_success.py does). Swarm envs also give eval/success_rate and
    eval/collision_rate: the share of agents whose episode ended at their goal or in a collision, and
    eval/uav_collision_rate the share whose collision was with another UAV.

    With B > 1 copies each copy flies its share of the episodes (``(episodes + i) // B`` for copy i,
    as SB3's evaluate_policy splits them) and its later episodes are ignored: counting the first
    ``episodes`` to end, whichever copy they come from, would favour short ones (a swarm that crashed early).
    """
    obs = env.reset(seed=seed)
    b, n = obs.shape[:2]
    target = [(episodes + i) // b for i in range(b)]
    counted = [0] * b
    ret = np.zeros((b, n))
    length = np.zeros(b)
    returns: list[float] = []
    lengths: list[float] = []
    goals: list[float] = []
    hits: list[float] = []
    uav_hits: list[float] = []
    from policies.base import to_env_actions

    while len(returns) < episodes:
        a = np.asarray(act(np.ascontiguousarray(obs.reshape(b * n, -1), dtype=np.float32)))
        st = env.step(to_env_actions(a, spec, b, n))
        ret += np.where(st.active, st.rewards, 0.0)
        length += 1
        for i in np.flatnonzero(copies_reset(st.terminated, st.truncated, st.active)):
            if counted[i] >= target[i]:  # this copy flew its share
                ret[i], length[i] = 0.0, 0
                continue
            counted[i] += 1
            flew = _flew(st.info, i, n)
            returns.append(float(ret[i][flew].mean()))
            lengths.append(float(length[i]))
            if "outcome" in st.info:
                goals.append(float(np.mean(st.info["outcome"][i][flew] == OUTCOME_GOAL)))
                hits.append(float(np.mean(st.info["outcome"][i][flew] == OUTCOME_COLLISION)))
            if "hit" in st.info:
                uav_hits.append(float(np.mean(st.info["hit"][i][flew] == HIT_UAV_CODE)))
            ret[i] = 0.0
            length[i] = 0
        obs = st.obs
    out = {
        "eval/return": float(np.mean(returns)),
        "eval/return_std": float(np.std(returns)),
        "eval/length": float(np.mean(lengths)),
    }
    if goals:
        out["eval/success_rate"] = float(np.mean(goals))
        out["eval/collision_rate"] = float(np.mean(hits))
    if uav_hits:
        out["eval/uav_collision_rate"] = float(np.mean(uav_hits))
    return out


def eval_score(row: dict[str, float]) -> tuple[float, float]:
    """What makes an evaluation better: success rate first (when the env has one), then return."""
    return (row.get("eval/success_rate", 0.0), row["eval/return"])


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """torch.save to a temp file beside ``path``, then os.replace: readers never see half a file."""
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    torch.save(payload, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: Path) -> dict[str, Any]:
    """A checkpoint written by :func:`save_checkpoint`; TrainError when missing or corrupt."""
    if not path.is_file():
        raise TrainError(f"no checkpoint at {path}")
    try:
        # our own files: the pickled env and numpy RNG states need full unpickling
        ck = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure means a bad file
        raise TrainError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {str(exc)[:120]})") from None
    if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT:
        raise TrainError(f"{path}: not a swarm checkpoint (format {CHECKPOINT_FORMAT!r} expected)")
    return ck


def build_agent(algo: str, spec: SpaceSpec, num_envs: int, num_agents: int, cfg: Any, seed: int) -> Any:
    mod = algo_module(algo)
    try:
        return mod.Agent(spec, num_envs, num_agents, cfg, seed)
    except ValueError as exc:
        raise TrainError(str(exc)) from None


def eval_weights_path(run_dir: Path, step: int) -> Path:
    """Where a run keeps the actor's weights of its evaluation at ``step`` (env steps)."""
    return Path(run_dir) / EVALS / f"step_{int(step):09d}.pt"


def eval_steps(run_dir: Path) -> list[int]:
    """The env steps of the evaluations whose weights a run kept (:data:`EVALS`), ascending."""
    out = []
    for f in (Path(run_dir) / EVALS).glob("step_*.pt"):
        try:
            out.append(int(f.stem.removeprefix("step_")))
        except ValueError:
            continue
    return sorted(out)


def agent_from_run(run_dir: Path, which: str = "last") -> tuple[Any, dict[str, Any]]:
    """(agent with the checkpoint's weights, run.json metadata) of a run folder (for export/eval).

    which: "last" (checkpoint.pt, the end of training), "best" (best.pt, the best evaluation) or
    an evaluation's env step as digits ("600000": evals/step_000600000.pt).
    """
    if which not in ("last", "best") and not which.isdigit():
        raise TrainError(f"checkpoint must be 'last', 'best' or an evaluation's step, got {which!r}")
    from policies.config import build_config

    meta_path = run_dir / "run.json"
    if not meta_path.is_file():
        raise TrainError(f"{run_dir}: not a training run folder (no run.json)")
    try:
        meta = json.loads(meta_path.read_text())
        spec = SpaceSpec(
            **{
                **meta["spec"],
                "obs_names": tuple(meta["spec"]["obs_names"]),
                "act_names": tuple(meta["spec"]["act_names"]),
            }
        )
        cfg = build_config(algo_module(meta["algo"]).Config, meta["config"], f"{meta_path}: config")
    except (ValueError, KeyError, TypeError) as exc:
        raise TrainError(f"{meta_path}: unreadable run metadata ({exc})") from None
    if which in ("last", "best"):
        path = run_dir / (CHECKPOINT if which == "last" else BEST)
    else:
        path = eval_weights_path(run_dir, int(which))
    if which == "best" and not path.is_file():
        raise TrainError(f"{run_dir}: no best.pt (it is written at the run's periodic evaluations)")
    if which.isdigit() and not path.is_file():
        kept = eval_steps(run_dir)
        listed = ", ".join(map(str, kept[:12])) + (" ..." if len(kept) > 12 else "") if kept else "none"
        raise TrainError(f"{run_dir}: no evaluation weights at step {int(which)} (kept: {listed})")
    ck = load_checkpoint(path)
    agent = build_agent(meta["algo"], spec, meta["num_envs"], meta["num_agents"], cfg, meta["seed"])
    try:
        if which == "last":
            agent.load_state_dict(ck["agent"])
        else:
            agent.export_module().load_state_dict(ck["actor"])
    except (KeyError, RuntimeError, ValueError, TypeError) as exc:
        raise TrainError(f"{path}: does not fit the run's config ({str(exc)[:160]})") from None
    meta["checkpoint_step"] = ck["step"]
    meta["checkpoint"] = which if which in ("last", "best") else "eval"
    if "eval" in ck:
        meta["checkpoint_eval"] = ck["eval"]
    return agent, meta


def train(job: TrainSpec) -> dict[str, Any]:
    """Run (or resume) one job; returns a summary (final step, last eval return, run folder)."""
    torch.set_num_threads(job.threads)
    # numpy's BLAS too: acting runs the actor's forward in numpy (policies.networks), and OpenBLAS's
    # own threads spin-wait on a busy machine (a 256x256 forward of 80 rows took 12.8 ms with 2
    # threads beside other work, 1.4 ms with 1). Process-wide, as torch.set_num_threads is.
    threadpool_limits(limits=job.threads, user_api="blas")
    if job.steps < 1:
        raise TrainError(f"--steps must be >= 1, got {job.steps}")
    mod = algo_module(job.algo)
    out = Path(job.out)
    ck: dict[str, Any] | None = None
    if job.resume:
        # a run killed while writing a checkpoint leaves its temp file (the checkpoint itself is whole:
        # save_checkpoint replaces it atomically)
        for stale in (*out.glob(CHECKPOINT + ".tmp*"), *out.glob(BEST + ".tmp*"), *out.glob(EVALS + "/*.tmp*")):
            stale.unlink(missing_ok=True)
        ck = load_checkpoint(out / CHECKPOINT)
        for later in eval_steps(out):  # evaluations after the checkpoint are flown again
            if later > ck["step"]:
                eval_weights_path(out, later).unlink()
        meta = json.loads((out / "run.json").read_text())
        for k in ("env", "algo", "seed", "scenario"):
            setattr(job, k, meta[k])
        # the evaluation and checkpoint schedule the run was started with, unless given again
        for k, v in meta.get("schedule", {}).items():
            if not getattr(job, k):
                setattr(job, k, int(v))
        job.env_options = meta.get("env_options", {})
        job.allow_test_map = bool(meta.get("allow_test_map", False))
        cfg_values = meta["config"]
        from policies.config import build_config

        try:
            cfg = build_config(mod.Config, cfg_values, f"{out}/run.json: config")
        except ValueError as exc:
            raise TrainError(str(exc)) from None
        source = meta.get("config_source", "")
    else:
        try:
            cfg, source = load_config(mod.Config, job.env, job.algo, job.overrides)
        except ValueError as exc:
            raise TrainError(str(exc)) from None

    if hasattr(cfg, "total_steps"):
        cfg.total_steps = job.steps  # for learning-rate schedules
    if not job.allow_test_map:
        check_not_test_map(job.env, job.scenario)
    env = make_env(job.env, cfg.num_envs, job.scenario, job.env_options)
    # one copy for the evaluation, in this process (the training env's worker processes are its own)
    eval_env = make_env(job.env, 1, job.scenario, {k: v for k, v in job.env_options.items() if k != "workers"})
    spec: SpaceSpec = env.spec
    b, n = env.num_envs, env.num_agents
    agent = build_agent(job.algo, spec, b, n, cfg, job.seed)

    eval_every = job.eval_every or max(job.steps // 10, 1)
    ckpt_every = job.checkpoint_every or max(job.steps // 10, 1)
    job.eval_episodes = job.eval_episodes or 5
    meta = {
        "env": job.env,
        "algo": job.algo,
        "seed": job.seed,
        "scenario": job.scenario,
        "env_options": job.env_options,
        "allow_test_map": job.allow_test_map,
        "num_envs": b,
        "num_agents": n,
        "spec": _spec_dict(spec),
        "config": dataclasses.asdict(cfg),
        "config_source": source,
        "steps": job.steps,
        "schedule": {"eval_every": eval_every, "eval_episodes": job.eval_episodes, "checkpoint_every": ckpt_every},
    }
    meta["config"]["hidden"] = list(cfg.hidden)
    out.mkdir(parents=True, exist_ok=True)
    (out / "run.json").write_text(json.dumps(meta, indent=2, default=list) + "\n")
    run_table = {k: meta[k] for k in ("env", "algo", "seed", "steps", "num_envs", "num_agents", "config_source")}
    run_table["scenario"] = job.scenario or ""
    (out / "config.toml").write_text(
        f"# resolved config of this run ({job.algo} on {job.env})\n" + to_toml({**meta["config"], "run": run_table})
    )
    if job.scenario and not (out / "scenario.toml").exists():
        (out / "scenario.toml").write_text(Path(job.scenario).read_text())

    # --- state that a checkpoint restores ---
    step = 0
    obs = env.reset(seed=job.seed)
    ep_ret = np.zeros((b, n))
    ep_len = np.zeros(b)
    recent: deque[float] = deque(maxlen=20)
    recent_goal: deque[float] = deque(maxlen=20)  # share of agents at their goal, swarm envs
    elapsed = 0.0
    if ck is not None:
        agent.load_state_dict(ck["agent"])
        step, elapsed = int(ck["step"]), float(ck["elapsed"])
        loop = ck["loop"]
        ep_ret, ep_len, recent = loop["ep_ret"], loop["ep_len"], deque(loop["recent"], maxlen=20)
        recent_goal = deque(loop.get("recent_goal", []), maxlen=20)
        torch.set_rng_state(ck["torch_rng"])
        if ck.get("env") is not None:
            env.close()
            env = pickle.loads(ck["env"])
            obs = loop["obs"]
        else:
            ep_ret[:] = 0.0
            ep_len[:] = 0
    else:
        torch.manual_seed(job.seed)
    from policies.logger import RunLogger

    logger = RunLogger(out, tensorboard=job.tensorboard, resume_step=step if ck is not None else None)

    def checkpoint() -> None:
        try:
            env_blob: bytes | None = pickle.dumps(env)
        except Exception:  # noqa: BLE001 - envs holding C handles cannot be pickled: inexact resume
            env_blob = None
        save_checkpoint(
            out / CHECKPOINT,
            {
                "format": CHECKPOINT_FORMAT,
                "algo": job.algo,
                "env_name": job.env,
                "spec": _spec_dict(spec),
                "step": step,
                "elapsed": elapsed + (time.perf_counter() - t0),
                "agent": agent.state_dict(),
                "torch_rng": torch.get_rng_state(),
                "env": env_blob,
                "loop": {"obs": obs, "ep_ret": ep_ret, "ep_len": ep_len, "recent": list(recent),
                         "recent_goal": list(recent_goal)},
            },
        )

    bar: Any = None
    if job.progress:
        from tqdm import tqdm

        bar = tqdm(total=job.steps, initial=step, unit="step", dynamic_ncols=True, desc=f"{job.algo} {job.env}")
    t0 = time.perf_counter()
    last_log_t, last_log_step = t0, step
    transitions = 0  # agent transitions since the last log: agents that acted (procedural worlds fly fewer than n)
    losses: dict[str, list[float]] = {}
    next_eval = (step // eval_every + 1) * eval_every
    next_ckpt = (step // ckpt_every + 1) * ckpt_every
    next_log = (step // job.log_every + 1) * job.log_every
    last_eval: dict[str, float] = {}
    best_eval: dict[str, float] | None = load_checkpoint(out / BEST).get("eval") if (out / BEST).is_file() else None
    interrupted = False
    stop, restore_signals = _catch_stop_signals()
    try:
        while step < job.steps:
            if stop.is_set():  # SIGINT / SIGTERM: between two steps, so the checkpoint resumes exactly
                checkpoint()
                interrupted = True
                break
            actions = agent.act(obs, np.ones((b, n), bool))
            st = env.step(actions)
            reset = copies_reset(st.terminated, st.truncated, st.active)
            nxt = true_next_obs(st.obs, st.info, reset)
            for k, v in agent.observe(obs, from_env_actions(actions, spec), st, nxt).items():
                losses.setdefault(k, []).append(v)
            ep_ret += np.where(st.active, st.rewards, 0.0)
            transitions += int(np.count_nonzero(st.active))
            ep_len += 1
            for i in np.flatnonzero(reset):
                flew = _flew(st.info, i, n)
                recent.append(float(ep_ret[i][flew].mean()))
                if "outcome" in st.info:
                    recent_goal.append(float(np.mean(st.info["outcome"][i][flew] == OUTCOME_GOAL)))
                ep_ret[i] = 0.0
                ep_len[i] = 0
            obs = st.obs
            step += b
            if bar is not None:
                bar.update(b)
            if step >= next_log or step >= job.steps:
                now = time.perf_counter()
                rate = (step - last_log_step) / max(now - last_log_t, 1e-9)
                per_s = transitions / max(now - last_log_t, 1e-9)
                row = {"train/steps_per_s": rate, "train/agent_transitions_per_s": per_s}
                transitions = 0
                if recent:
                    row["train/episode_return"] = float(np.mean(recent))
                if recent_goal:
                    row["train/success_rate"] = float(np.mean(recent_goal))
                row.update({k: float(np.mean(v)) for k, v in losses.items()})
                logger.log(step, elapsed + now - t0, row)
                losses.clear()
                last_log_t, last_log_step = now, step
                next_log += job.log_every
                if bar is not None and recent:
                    post = {"ret": f"{np.mean(recent):.2f}"}
                    if recent_goal:
                        post["goal"] = f"{np.mean(recent_goal):.0%}"
                    bar.set_postfix(post, refresh=False)
            if step >= next_eval or step >= job.steps:
                last_eval = evaluate(agent, eval_env, job.eval_episodes, seed=job.seed + 1_000_003)
                logger.log(step, elapsed + time.perf_counter() - t0, last_eval)
                # the actor only: what export and evaluation use (no replay buffer, no optimiser)
                weights = {"format": CHECKPOINT_FORMAT, "algo": job.algo, "env_name": job.env,
                           "spec": _spec_dict(spec), "step": step, "eval": last_eval,
                           "actor": {k: v.detach().clone() for k, v in agent.export_module().state_dict().items()}}
                if job.keep_evals:
                    (out / EVALS).mkdir(exist_ok=True)
                    save_checkpoint(eval_weights_path(out, step), weights)
                if best_eval is None or eval_score(last_eval) > eval_score(best_eval):
                    best_eval = last_eval
                    save_checkpoint(out / BEST, weights)
                next_eval += eval_every
            if step >= next_ckpt or step >= job.steps:
                checkpoint()
                next_ckpt += ckpt_every
    finally:
        restore_signals()
        if bar is not None:
            bar.close()
        logger.close()
        env.close()
        eval_env.close()
    return {
        "run_dir": str(out),
        "step": step,
        "eval_return": last_eval.get("eval/return"),
        "best_eval": best_eval,
        "train_return": float(np.mean(recent)) if recent else None,
        "elapsed_s": elapsed + time.perf_counter() - t0,
        "interrupted": interrupted,
    }


def _catch_stop_signals() -> tuple[threading.Event, Callable[[], None]]:
    """SIGINT and SIGTERM set the returned event instead of stopping the process (main thread only;
    elsewhere the event never fires), so training stops between two steps with a checkpoint; the
    second call restores the previous handlers. A second signal while stopping stops at once."""
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        return stop, lambda: None
    previous: dict[int, Any] = {int(sig): signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}

    def handler(signum: int, frame: Any) -> None:
        if stop.is_set():  # asked twice: the default behaviour
            signal.signal(signum, previous[signum])
            signal.raise_signal(signum)
        stop.set()

    for sig in previous:
        signal.signal(sig, handler)

    def restore() -> None:
        for sig, h in previous.items():
            signal.signal(sig, h)

    return stop, restore
