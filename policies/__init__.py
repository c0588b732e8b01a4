"""RL algorithms for the swarm: DDPG, SAC, PPO, TRPO and MADDPG in PyTorch; training, export.

Modules (nothing here is imported by ``import policies``; torch loads only with the algorithms):

* ``ddpg``, ``sac``, ``ppo``, ``trpo``, ``maddpg`` -- one algorithm each, read top to bottom:
  a ``Config`` dataclass (a docstring per field; defaults from the paper's Table 2) and an
  ``Agent(spec, num_envs, num_agents, cfg, seed)`` with ``act``/``observe``/``export_module``.
  DDPG/SAC/PPO/TRPO share one policy over the swarm and pool every agent's transitions; MADDPG
  has a shared decentralised actor and a centralised critic over all agents (CTDE).
* ``networks`` (MLPs, actors, critics, ObsNorm, soft_update), ``buffers`` (replay, rollout, GAE),
  ``logger`` (CSV + TensorBoard), ``config`` (presets in ``presets/``, validation).
* ``train`` -- the shared loop: ``train(TrainSpec(...))``, evaluation, atomic checkpoints, resume.
* ``export`` -- ``export_run(run_dir, out)``: the actor as ONNX + JSON sidecar.
* the exported policy runs without torch through :mod:`deploy.onnx_policy` (the deployment package).
* ``gym_adapter`` -- ``GymBatched``: B copies of a Gymnasium env as a BatchedEnv (N = 1).
* ``toy_envs`` -- tiny batched envs with known optima (``toy:bandit``, ``toy:bandit-discrete``, ``toy:signal``).
"""
