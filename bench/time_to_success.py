"""Wall-clock to a working swarm policy: ours against the library a user would pick instead.

    .venv/bin/python bench/time_to_success.py [--env p2d|course3d] [--algos ppo,sac,ddpg,trpo,maddpg,mappo]
        [--budget-s 1800] [--eval-every 20000] [--eval-episodes 5] [--seed 0] [--out DIR]

For each algorithm, two trainings run one after the other on the same task, each in its own
process with one torch thread:

* **ours**: ``policies.train.train`` with the project's preset for that env and algorithm
  (``policies/presets/<env>/<algo>.toml``), exactly as ``swarm train`` runs it;
* **the peer**: Stable-Baselines3 (PPO, SAC, DDPG; TRPO from sb3-contrib) over the PettingZoo env
  (``flightsim.envs.make``) through SuperSuit's vector-env wrappers with parameter sharing
  (``black_death_v3`` keeps the finished UAVs' slots, as SuperSuit needs a fixed agent set;
  ``pettingzoo_env_to_vec_env_v1``, ``concat_vec_envs_v1`` with as many copies as our preset),
  with the same network sizes and the same hyperparameters wherever both define one (rates,
  batch and rollout sizes, epochs, gamma, GAE lambda, clip range, entropy bonus, target KL,
  buffer, tau, exploration noise, warm-up), and ``VecNormalize`` where our preset normalises
  observations or scales rewards.

Both sides are scored by the same code: ``policies.train.evaluate_policy`` (deterministic
actions) on a one-copy batched env of the same scenario, every ``--eval-every`` env steps (summed
over copies; the peer's count is divided by the swarm size, since SuperSuit counts one step per
agent), ``--eval-episodes`` episodes with the same evaluation seed. Time is wall-clock from the
start of training, evaluation included on both sides. A side succeeds at its first evaluation
with success rate >= 0.8 (P2D: the share of UAVs at their target; Course3D, ``--env course3d``:
4 of 6 UAVs through the whole course, also 0.67 of agents reaching the goal). A side that has not
succeeded within ``--budget-s`` reports the budget and ``reached: false``.

Prints one JSON object ``{algo: {ours_s, peer_s, ratio, reached_ours, reached_peer, ...}}``
(ratio = peer_s / ours_s: how many times faster ours is) as its last line, and with ``--out``
writes it there as ``time_to_success.json`` with the machine it ran on (and its load average before
and after each training: the two sides run one after the other, so a busy machine shows there).

``--seeds 0,1,2`` repeats every algorithm over several seeds (the order of the two sides alternates
from seed to seed, so a drift in the machine's load falls on both): ``ours_s`` and ``peer_s`` are
then the medians over the seeds (a side that did not reach counts as the budget), ``ratio`` their
quotient, ``reached_*`` true when every seed reached, and ``seeds`` holds each seed's row.

MADDPG's and MAPPO's peers are BenchMARL's (``--algos maddpg,mappo``; MAPPO is timed against our
parameter-shared PPO): the same env through TorchRL's PettingZoo wrapper (bench/_benchmarl.py), our
preset's values where BenchMARL has the setting (see :func:`run_benchmarl_peer`), scored by the same
``evaluate_policy``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import queue
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from _cli import Parser, emit, note  # noqa: E402

SCENARIOS = {"p2d": ROOT / "scenarios" / "p2d" / "map01_n6.toml", "course3d": ROOT / "scenarios" / "course3d.toml"}
THRESHOLD = {"p2d": 0.8, "course3d": 4.0 / 6.0 - 1e-9}
"""Success rate (share of agents at their goal) that counts as a working policy, per env."""
PEERS = {"ppo": "stable_baselines3.PPO", "sac": "stable_baselines3.SAC", "ddpg": "stable_baselines3.DDPG",
         "trpo": "sb3_contrib.TRPO", "maddpg": "benchmarl.MADDPG", "mappo": "benchmarl.MAPPO"}  # fmt: skip
OURS = {"mappo": "ppo"}
"""Our algorithm timed against a peer's, where the names differ (BenchMARL's MAPPO against our PPO,
parameter-shared; the other peers are the same algorithm)."""
EVAL_SEED = 1_000_003
"""Evaluation seed offset, as policies.train uses (seed + this)."""


class BenchError(Exception):
    """A bad argument (printed as one line, exit 2)."""


# --- the child processes: one training each, printing "EVAL <time_s> <success> <step>" lines ------


def _emit(t_s: float, success: float, step: int) -> None:
    print(f"EVAL {t_s:.3f} {success:.6f} {step}", flush=True)


def run_ours(env_name: str, algo: str, seed: int, eval_every: int, eval_episodes: int, out: Path) -> None:
    """Train with policies.train (the run folder in ``out``) and echo each evaluation as it is logged."""
    from policies.train import TrainSpec, train

    algo = OURS.get(algo, algo)
    job = TrainSpec(env=env_name, algo=algo, steps=10**10, out=out, seed=seed, scenario=str(SCENARIOS[env_name]),
                    eval_every=eval_every, eval_episodes=eval_episodes, checkpoint_every=10**10,
                    tensorboard=False, progress=False,
                    # the task is map 1 itself (a test map for generalisation, refused by default)
                    allow_test_map=True)  # fmt: skip
    stop = threading.Event()

    def follow() -> None:  # metrics.csv is flushed per row: echo eval rows as they appear
        csv_path, seen = out / "metrics.csv", 0
        while not stop.is_set():
            if csv_path.is_file():
                lines = csv_path.read_text().splitlines()[1:]
                for line in lines[seen:]:
                    step, t_s, key, value = line.split(",")
                    if key == "eval/success_rate":
                        _emit(float(t_s), float(value), int(step))
                seen = len(lines)
            stop.wait(0.5)

    threading.Thread(target=follow, daemon=True).start()
    train(job)


def _peer_kwargs(algo: str, cfg: Any, n_slots: int) -> dict[str, Any]:
    """SB3 constructor arguments carrying our preset's values where SB3 has the same setting."""
    kw: dict[str, Any] = {"policy_kwargs": {"net_arch": list(cfg.hidden)}, "gamma": cfg.gamma, "device": "cpu"}
    if algo == "ppo":
        kw.update(n_steps=max(cfg.rollout_size // n_slots, 2), batch_size=cfg.minibatch_size, n_epochs=cfg.n_epochs,
                  learning_rate=cfg.lr, gae_lambda=cfg.gae_lambda, clip_range=cfg.clip_range, ent_coef=cfg.ent_coef,
                  target_kl=cfg.target_kl or None)  # fmt: skip
    elif algo == "trpo":
        kw.update(n_steps=max(cfg.rollout_size // n_slots, 2), batch_size=cfg.critic_minibatch_size,
                  target_kl=cfg.max_kl, cg_max_steps=cfg.cg_iters, n_critic_updates=cfg.n_critic_updates,
                  learning_rate=cfg.critic_lr, gae_lambda=cfg.gae_lambda)  # fmt: skip
    else:  # sac, ddpg
        kw.update(buffer_size=cfg.buffer_size, batch_size=cfg.batch_size, tau=cfg.tau,
                  learning_starts=cfg.learning_starts * n_slots, train_freq=cfg.train_freq,
                  gradient_steps=cfg.gradient_steps, learning_rate=cfg.critic_lr)  # fmt: skip
    return kw


def run_peer(env_name: str, algo: str, seed: int, eval_every: int, eval_episodes: int) -> None:
    """Train the SB3 peer over SuperSuit and echo each evaluation (same evaluate_policy as ours)."""
    import importlib

    import numpy as np
    import supersuit as ss
    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from flightsim import envs
    from policies.base import algo_module
    from policies.config import load_config
    from policies.train import evaluate_policy, make_env

    torch.set_num_threads(1)
    cfg, _ = load_config(algo_module(algo).Config, env_name, algo, {})
    scenario = str(SCENARIOS[env_name])
    penv = envs.make(env_name, scenario=scenario)
    n_agents = len(penv.possible_agents)
    venv = ss.pettingzoo_env_to_vec_env_v1(ss.black_death_v3(penv))
    venv = ss.concat_vec_envs_v1(venv, cfg.num_envs, num_cpus=0, base_class="stable_baselines3")
    venv = VecMonitor(venv)
    norm_obs, norm_rew = bool(getattr(cfg, "obs_norm", False)), bool(getattr(cfg, "scale_rewards", False))
    if norm_obs or norm_rew:
        venv = VecNormalize(venv, norm_obs=norm_obs, norm_reward=norm_rew, gamma=cfg.gamma)
    kw = _peer_kwargs(algo, cfg, venv.num_envs)
    if algo == "ddpg":
        act_dim = venv.action_space.shape[0]
        kw["action_noise"] = NormalActionNoise(np.zeros(act_dim), cfg.noise_std * np.ones(act_dim))
    mod_name, cls_name = PEERS[algo].rsplit(".", 1)
    # SuperSuit's SB3 vec env has no seed(): seed the global generators as SB3 would, not the env
    set_random_seed(seed)
    model = getattr(importlib.import_module(mod_name), cls_name)("MlpPolicy", venv, verbose=0, **kw)
    eval_env = make_env(env_name, 1, scenario)
    spec = eval_env.spec
    t0 = time.perf_counter()

    def act(obs: np.ndarray) -> np.ndarray:
        x = venv.normalize_obs(obs) if isinstance(venv, VecNormalize) and norm_obs else obs
        return np.asarray(model.predict(x, deterministic=True)[0])

    class Evaluate(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.next_eval = eval_every

        def _on_step(self) -> bool:
            step = self.num_timesteps // n_agents  # SuperSuit: one timestep per agent slot
            if step >= self.next_eval:
                self.next_eval += eval_every
                row = evaluate_policy(act, spec, eval_env, eval_episodes, seed + EVAL_SEED)
                _emit(time.perf_counter() - t0, row.get("eval/success_rate", 0.0), step)
            return True

    model.learn(total_timesteps=10**12, callback=Evaluate())


def run_benchmarl_peer(env_name: str, algo: str, seed: int, eval_every: int, eval_episodes: int, out: Path) -> None:
    """Train BenchMARL's MADDPG or MAPPO on the same task (bench/_benchmarl.py) and echo each evaluation.

    Our preset's values go where BenchMARL has the setting: gamma, tau, buffer, batch (joint
    transitions, as BenchMARL's frames), warm-up, the exploration noise (constant: BenchMARL's
    annealing from 0.2 to 0.2), rollout size, epochs, minibatch (our agent rows / the swarm size), clip
    range, GAE lambda, entropy bonus, hidden widths and activation; one learning rate for actor and
    critic (BenchMARL has one: our critic's, as the SB3 peers get). Collection and updates alternate
    as ours: an update per ``train_freq`` steps of the ``num_envs`` copies (off-policy, in rounds of 50
    updates);
    MAPPO takes one rollout of our size per update. Not carried: our observation normalisation and
    PPO's KL stop (BenchMARL has neither).
    """
    import torch
    from _benchmarl import EvaluateEvery, SwarmTask
    from benchmarl.algorithms import MaddpgConfig, MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    from flightsim import envs
    from policies.base import algo_module
    from policies.config import load_config

    torch.set_num_threads(1)
    ours = OURS.get(algo, algo)
    cfg, _ = load_config(algo_module(ours).Config, env_name, ours, {})
    scenario = str(SCENARIOS[env_name])
    n_agents = len(envs.make(env_name, scenario=scenario).possible_agents)
    ex = ExperimentConfig.get_from_yaml()
    ex.loggers, ex.evaluation, ex.render, ex.create_json = [], False, False, False
    ex.save_folder, ex.checkpoint_interval, ex.checkpoint_at_end = str(out), 0, False
    ex.max_n_frames, ex.gamma, ex.sampling_device, ex.train_device = 10**12, cfg.gamma, "cpu", "cpu"
    if algo == "maddpg":
        rounds = 50
        ex.lr, ex.polyak_tau = cfg.critic_lr, cfg.tau
        ex.off_policy_n_envs_per_worker = cfg.num_envs
        ex.off_policy_collected_frames_per_batch = cfg.num_envs * cfg.train_freq * rounds
        ex.off_policy_n_optimizer_steps = cfg.gradient_steps * rounds
        ex.off_policy_train_batch_size, ex.off_policy_memory_size = cfg.batch_size, cfg.buffer_size
        ex.off_policy_init_random_frames = cfg.learning_starts
        ex.exploration_eps_init = ex.exploration_eps_end = cfg.noise_std
        alg: Any = MaddpgConfig.get_from_yaml()
        activation = torch.nn.ReLU
    else:  # mappo
        ex.lr = cfg.lr
        ex.on_policy_n_envs_per_worker = cfg.num_envs
        ex.on_policy_collected_frames_per_batch = max(cfg.rollout_size // n_agents, cfg.num_envs)
        ex.on_policy_n_minibatch_iters = cfg.n_epochs
        ex.on_policy_minibatch_size = max(cfg.minibatch_size // n_agents, 1)
        alg = MappoConfig.get_from_yaml()
        alg.clip_epsilon, alg.lmbda, alg.entropy_coef = cfg.clip_range, cfg.gae_lambda, cfg.ent_coef
        activation = torch.nn.Tanh if cfg.activation == "tanh" else torch.nn.ReLU
    model = MlpConfig(num_cells=list(cfg.hidden), layer_class=torch.nn.Linear, activation_class=activation)
    task = SwarmTask(env_name, {"scenario": scenario})
    exp = Experiment(task=task, algorithm_config=alg, model_config=model, critic_model_config=model, seed=seed,
                     config=ex, callbacks=[EvaluateEvery(env_name, scenario, eval_every, eval_episodes,
                                                         seed + EVAL_SEED)])  # fmt: skip
    exp.run()


# --- the parent: run each side under the budget, stop it at its first success ----------------------


def time_side(side: str, env_name: str, algo: str, args: argparse.Namespace, seed: int) -> dict[str, Any]:
    """{time_s, reached, evals: [(time_s, success, step)], load: (before, after)} of one side's training."""
    load_before = _load1()
    with tempfile.TemporaryDirectory(prefix=f"tts_{side}_{algo}_") as tmp:
        cmd = [sys.executable, __file__, "--child", side, "--env", env_name, "--algos", algo]
        cmd += ["--seed", str(seed), "--eval-every", str(args.eval_every)]
        cmd += ["--eval-episodes", str(args.eval_episodes), "--run-dir", tmp]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        t0 = time.monotonic()
        lines: queue.Queue[str] = queue.Queue()
        assert proc.stdout is not None and proc.stderr is not None
        err_tail: list[str] = []
        threading.Thread(target=lambda: [lines.put(x) for x in proc.stdout], daemon=True).start()  # type: ignore[union-attr]
        err_reader = threading.Thread(target=lambda: [err_tail.append(x) for x in proc.stderr], daemon=True)  # type: ignore[union-attr]
        err_reader.start()
        evals: list[tuple[float, float, int]] = []
        reached, t_s = False, float(args.budget_s)
        try:
            while not reached and time.monotonic() - t0 < args.budget_s and proc.poll() is None:
                try:
                    line = lines.get(timeout=0.5)
                except queue.Empty:
                    continue
                if line.startswith("EVAL "):
                    _, ts, succ, step = line.split()
                    evals.append((float(ts), float(succ), int(step)))
                    if float(succ) >= THRESHOLD[env_name] and float(ts) <= args.budget_s:
                        reached, t_s = True, float(ts)
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.wait()
        err_reader.join(timeout=5.0)  # the child's last words (its error line) are read before we look
        err = "".join(err_tail[-5:])
        if proc.returncode not in (0, -9, None) and not reached:
            tail = err.strip().splitlines()[-1] if err.strip() else f"exit {proc.returncode}"
            raise RuntimeError(f"{side} {algo} training failed: {tail}")
    return {"time_s": t_s, "reached": reached, "evals": evals, "load": [load_before, _load1()]}


def _load1() -> float | None:
    """The 1-minute load average (None where the OS has none)."""
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return None


def time_algo(algo: str, args: argparse.Namespace) -> dict[str, Any]:
    """One algorithm's row over ``args.seed_list`` (module docstring)."""
    rows: list[dict[str, Any]] = []
    for k, seed in enumerate(args.seed_list):
        row: dict[str, Any] = {"seed": seed}
        sides = args.side_list if k % 2 == 0 else args.side_list[::-1]
        for side in sides:
            r = time_side(side, args.env, algo, args, seed)
            note(f"{algo} seed {seed} {side}: {'reached' if r['reached'] else 'not reached'} at {r['time_s']:.0f} s "
                 f"({len(r['evals'])} evaluations)")  # fmt: skip
            row[f"{side}_s"], row[f"reached_{side}"] = r["time_s"], r["reached"]
            row[f"evals_{side}"], row[f"load_{side}"] = r["evals"], r["load"]
        if "ours_s" in row and "peer_s" in row:
            row["ratio"] = row["peer_s"] / row["ours_s"]
        rows.append(row)
    if len(rows) == 1:
        return rows[0]
    out: dict[str, Any] = {}
    for side in args.side_list:
        out[f"{side}_s"] = float(statistics.median(r[f"{side}_s"] for r in rows))
        out[f"reached_{side}"] = all(r[f"reached_{side}"] for r in rows)
    if "ours_s" in out and "peer_s" in out:
        out["ratio"] = out["peer_s"] / out["ours_s"]
        out["ratio_per_seed"] = [r["ratio"] for r in rows]
    out["seeds"] = rows
    return out


def machine() -> dict[str, Any]:
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(), "os": platform.platform()}


def parse(argv: list[str]) -> argparse.Namespace:
    ap = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", default="p2d", help="p2d (map 1, 6 UAVs) or course3d (the shipped course)")
    ap.add_argument(
        "--algos",
        default="ppo,sac,ddpg,trpo",
        help="comma-separated: ppo, sac, ddpg, trpo (SB3 peers), maddpg, mappo "
        "(BenchMARL peers; mappo: against our PPO)",
    )
    ap.add_argument("--budget-s", type=float, default=1800.0, help="wall seconds per side and algorithm")
    ap.add_argument("--eval-every", type=int, default=20_000, help="env steps (summed over copies) between evals")
    ap.add_argument("--eval-episodes", type=int, default=5, help="episodes per evaluation")
    ap.add_argument("--seed", type=int, default=0, help="the seed of a one-seed run (see --seeds)")
    ap.add_argument("--seeds", default=None, help="comma-separated seeds (default: --seed); medians over them")
    ap.add_argument("--sides", default="ours,peer", help="ours, peer or both (default)")
    ap.add_argument("--out", type=Path, help="write time_to_success.json (figures and machine) here")
    ap.add_argument("--child", choices=["ours", "peer"], help=argparse.SUPPRESS)
    ap.add_argument("--run-dir", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.env not in SCENARIOS:
        raise BenchError(f"--env: expected p2d or course3d, got {args.env!r}")
    args.algo_list = [a.strip() for a in args.algos.split(",") if a.strip()]
    for a in args.algo_list:
        if a not in PEERS:
            raise BenchError(f"--algos: unknown algorithm {a!r}; expected some of {', '.join(PEERS)}")
    args.side_list = [s.strip() for s in args.sides.split(",") if s.strip()]
    if not args.side_list or any(s not in ("ours", "peer") for s in args.side_list):
        raise BenchError(f"--sides: expected ours and/or peer, got {args.sides!r}")
    try:
        args.seed_list = [int(x) for x in args.seeds.split(",") if x.strip()] if args.seeds else [args.seed]
    except ValueError:
        raise BenchError(f"--seeds: expected comma-separated integers, got {args.seeds!r}") from None
    if not args.seed_list:
        raise BenchError("--seeds: no seed given")
    if args.budget_s <= 0 or args.eval_every < 1 or args.eval_episodes < 1:
        raise BenchError("--budget-s must be > 0, --eval-every and --eval-episodes >= 1")
    return args


def main(argv: list[str]) -> int:
    try:
        args = parse(argv)
    except BenchError as exc:
        print(f"time_to_success.py: error: {exc}", file=sys.stderr)
        return 2
    if args.child is not None:
        algo = args.algo_list[0]
        if args.child == "ours":
            run_ours(args.env, algo, args.seed, args.eval_every, args.eval_episodes, args.run_dir)
        elif PEERS[algo].startswith("benchmarl."):
            run_benchmarl_peer(args.env, algo, args.seed, args.eval_every, args.eval_episodes, args.run_dir)
        else:
            run_peer(args.env, algo, args.seed, args.eval_every, args.eval_episodes)
        return 0
    result: dict[str, Any] = {algo: time_algo(algo, args) for algo in args.algo_list}
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        doc = {"env": args.env, "budget_s": args.budget_s, "eval_every": args.eval_every}
        doc.update(eval_episodes=args.eval_episodes, seeds=args.seed_list, machine=machine(), results=result)
        (args.out / "time_to_success.json").write_text(json.dumps(doc, indent=1) + "\n")
    emit(result)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
