"""Unit tests of policies/: configs and presets, buffers and GAE, the gym adapter, networks, and
fast learning checks of every algorithm on tiny envs with known optima (toy_envs)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from policies import config as pconfig
from policies.base import ALGOS, algo_module
from policies.buffers import ReplayBuffer, copies_reset, gae, true_next_obs
from policies.gym_adapter import GymBatched
from policies.train import TrainSpec, train

torch.set_num_threads(1)


# --- configs and presets -------------------------------------------------------------------------


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("env", ["p2d", "course3d", "gym:Pendulum-v1", "gym:CartPole-v1"])
def test_every_preset_loads_and_validates(env: str, algo: str) -> None:
    cfg, where = pconfig.load_config(algo_module(algo).Config, env, algo)
    assert dataclasses.is_dataclass(cfg)
    if env in ("p2d", "course3d"):
        assert where.endswith(f"{env}/{algo}.toml")


def test_table2_defaults() -> None:
    """The dataclass defaults carry the paper's Table 2."""
    sac, ddpg, ppo = (algo_module(a).Config() for a in ("sac", "ddpg", "ppo"))
    trpo, maddpg = algo_module("trpo").Config(), algo_module("maddpg").Config()
    assert (sac.buffer_size, sac.batch_size, sac.gamma, sac.tau) == (20_480, 2048, 0.99, 0.005)
    assert (ddpg.buffer_size, ddpg.batch_size, ddpg.tau, ddpg.noise_std) == (100_000, 256, 0.005, 0.2)
    assert (ppo.rollout_size, ppo.clip_range, ppo.gae_lambda, ppo.gamma) == (2048, 0.2, 0.95, 0.99)
    assert (trpo.rollout_size, trpo.max_kl, trpo.gae_lambda) == (5000, 0.01, 0.97)
    assert (maddpg.buffer_size, maddpg.batch_size, maddpg.gamma, maddpg.tau, maddpg.noise_std) == (
        1_000_000,
        1024,
        0.95,
        0.01,
        0.2,
    )


def test_config_validation_messages() -> None:
    cls = algo_module("sac").Config
    with pytest.raises(pconfig.ConfigError, match=r"batchsize: unknown key \(did you mean 'batch_size'"):
        pconfig.build_config(cls, {"batchsize": 3})
    with pytest.raises(pconfig.ConfigError, match="batch_size: expected an integer"):
        pconfig.build_config(cls, {"batch_size": "big"})
    with pytest.raises(pconfig.ConfigError, match="gamma must be in"):
        pconfig.build_config(cls, {"gamma": 1.5})
    with pytest.raises(pconfig.ConfigError, match="hidden"):
        pconfig.build_config(cls, {"hidden": [64, "x"]})
    assert pconfig.parse_override("hidden=[32, 32]") == ("hidden", [32, 32])
    assert pconfig.parse_override("actor_update=joint") == ("actor_update", "joint")
    cfg, _ = pconfig.load_config(cls, "p2d", "sac", {"batch_size": 64})
    assert cfg.batch_size == 64 and cfg.buffer_size == 20_480


# --- buffers, GAE, step bookkeeping ----------------------------------------------------------------


def test_replay_buffer_wraps_and_samples_reproducibly() -> None:
    buf = ReplayBuffer(5, {"x": ((2,), torch.float32), "r": ((), torch.float32)}, seed=1)
    for i in range(3):
        buf.add(x=np.full((3, 2), i, np.float32), r=np.arange(3, dtype=np.float32) + 10 * i)
    assert buf.size == 5 and buf.pos == 4
    # 9 rows into 5 slots: the newest five survive, the ring position wrapped to 9 % 5
    assert sorted(buf.data["r"].tolist()) == [11.0, 12.0, 20.0, 21.0, 22.0]
    state = buf.state_dict()
    a = buf.sample(4)["r"]
    buf.load_state_dict(state)
    assert torch.equal(buf.sample(4)["r"], a)


def test_gae_matches_hand_computation() -> None:
    gamma, lam = 0.9, 0.8
    r = np.array([[1.0], [2.0], [3.0]], np.float32)
    v = np.array([[0.5], [0.4], [0.3]], np.float32)
    nv = np.array([[0.4], [0.3], [0.7]], np.float32)  # V(s_{t+1}); the last is a truncation bootstrap
    term = np.zeros((3, 1), bool)
    ended = np.array([[False], [False], [True]])
    adv, ret = gae(r, v, nv, term, ended, gamma, lam)
    d = r[:, 0] + gamma * nv[:, 0] - v[:, 0]
    a2 = d[2]
    a1 = d[1] + gamma * lam * a2
    a0 = d[0] + gamma * lam * a1
    np.testing.assert_allclose(adv[:, 0], [a0, a1, a2], rtol=1e-6)
    np.testing.assert_allclose(ret, adv + v)
    # termination: no bootstrap at all
    adv_t, _ = gae(r[2:], v[2:], nv[2:], np.ones((1, 1), bool), np.ones((1, 1), bool), gamma, lam)
    np.testing.assert_allclose(adv_t[0, 0], r[2, 0] - v[2, 0], rtol=1e-6)


def test_true_next_obs_uses_final_obs_of_reset_copies() -> None:
    obs = np.zeros((2, 2, 1), np.float32)
    term = np.array([[True, True], [True, False]])
    active = np.ones((2, 2), bool)
    reset = copies_reset(term, np.zeros_like(term), active)
    assert reset.tolist() == [True, False]
    nxt = true_next_obs(obs, {"final_obs": [np.ones((2, 1)), None]}, reset)
    assert nxt[0].tolist() == [[1.0], [1.0]] and nxt[1].tolist() == [[0.0], [0.0]]
    # an agent that ended earlier (inactive) does not keep its copy from resetting
    assert copies_reset(np.array([[False, True]]), np.zeros((1, 2), bool), np.array([[False, True]])).tolist() == [True]


def test_gym_adapter_shapes_scaling_and_autoreset() -> None:
    env = GymBatched("Pendulum-v1", num_envs=3)
    assert (env.spec.obs_dim, env.spec.act_dim, env.spec.discrete) == (3, 1, False)
    obs = env.reset(seed=0)
    assert obs.shape == (3, 1, 3) and obs.dtype == np.float32
    assert env._to_gym(np.array([1.0]))[0] == pytest.approx(2.0)  # [-1, 1] -> Pendulum's [-2, 2]
    assert env._to_gym(np.array([-3.0]))[0] == pytest.approx(-2.0)
    for _ in range(200):
        st = env.step(np.zeros((3, 1, 1), np.float32))
    assert st.truncated.all() and all(f is not None for f in st.info["final_obs"])
    cp = GymBatched("CartPole-v1", num_envs=2)
    assert (cp.spec.discrete, cp.spec.n_choices, cp.spec.act_dim) == (True, 2, 1)
    cp.reset(seed=1)
    assert cp.step(np.zeros((2, 1), np.int64)).obs.shape == (2, 1, 4)


def test_squashed_gaussian_logprob_matches_torch_distributions() -> None:
    from policies.networks import SquashedGaussianActor

    torch.manual_seed(0)
    actor = SquashedGaussianActor(3, 2, (16, 16))
    obs = torch.randn(64, 3)
    gen = torch.Generator().manual_seed(3)
    a, logp = actor.sample(obs, gen)
    mean, log_std = actor._mean_log_std(obs)
    u = torch.atanh(a.clamp(-0.999999, 0.999999))
    ref = torch.distributions.Normal(mean, log_std.exp()).log_prob(u).sum(-1) - torch.log(1 - a.square() + 1e-12).sum(
        -1
    )
    torch.testing.assert_close(logp, ref, atol=2e-3, rtol=1e-3)


@pytest.mark.parametrize("activation", ["relu", "tanh", "elu"])
def test_numpy_acting_forwards_equal_torch(activation: str) -> None:
    """The *_numpy methods used for acting are the torch functions up to float32 rounding, with the
    same random draws (same generator state in, same state out)."""
    from policies.networks import (
        CategoricalActor,
        DeterministicActor,
        GaussianActor,
        SquashedGaussianActor,
        VCritic,
    )

    torch.manual_seed(0)
    obs = torch.randn(7, 5) * 3
    x = obs.numpy()

    def gens() -> tuple[torch.Generator, torch.Generator]:
        return torch.Generator().manual_seed(4), torch.Generator().manual_seed(4)

    det = DeterministicActor(5, 2, (16, 8), activation)
    np.testing.assert_allclose(det.forward_numpy(x), det(obs).detach().numpy(), rtol=1e-5, atol=1e-6)

    sq = SquashedGaussianActor(5, 2, (16, 8), activation)
    g1, g2 = gens()
    np.testing.assert_allclose(sq.sample_action_numpy(x, g1), sq.sample(obs, g2)[0].detach().numpy(), atol=1e-5)
    assert torch.equal(g1.get_state(), g2.get_state())

    gauss = GaussianActor(5, 2, (16, 8), activation, log_std_init=-0.5, obs_norm=True)
    gauss.norm.update(obs * 2 + 1)
    g1, g2 = gens()
    (a_np, lp_np), (a_t, lp_t) = gauss.sample_numpy(x, g1), gauss.sample(obs, g2)
    np.testing.assert_allclose(a_np, a_t.detach().numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(lp_np, lp_t.detach().numpy(), rtol=1e-5, atol=1e-5)
    assert torch.equal(g1.get_state(), g2.get_state())
    critic = VCritic(5, (16, 8), activation, obs_norm=gauss.norm)
    np.testing.assert_allclose(critic.forward_numpy(x), critic(obs).detach().numpy(), rtol=1e-5, atol=1e-6)

    cat = CategoricalActor(5, 3, 4, (16, 8), activation)
    g1, g2 = gens()
    (a_np, lp_np), (a_t, lp_t) = cat.sample_numpy(x, g1), cat.sample(obs, g2)
    np.testing.assert_array_equal(a_np, a_t.numpy())
    np.testing.assert_allclose(lp_np, lp_t.detach().numpy(), rtol=1e-5, atol=1e-5)


def test_numpy_forward_sees_parameter_updates() -> None:
    """The numpy views share the parameters' memory, even after their storage is replaced."""
    from policies.networks import DeterministicActor

    actor = DeterministicActor(3, 1, (8,))
    x = np.ones((1, 3), np.float32)
    with torch.no_grad():
        for p in actor.parameters():
            p.add_(0.5)
    np.testing.assert_allclose(actor.forward_numpy(x), actor(torch.from_numpy(x)).detach().numpy(), rtol=1e-6)
    for p in actor.parameters():
        p.data = torch.zeros_like(p)
    assert np.all(actor.forward_numpy(x) == 0.0)


def test_replay_buffer_fields_are_views_of_one_storage() -> None:
    buf = ReplayBuffer(10, {"o": ((2, 3), torch.float32), "a": ((1,), torch.float32), "r": ((), torch.float32)}, seed=0)
    buf.add(o=np.arange(24, dtype=np.float32).reshape(4, 2, 3), a=np.ones((4, 1)), r=np.arange(4.0))
    assert buf.storage.shape[1] == 2 * 3 + 1 + 1
    d = buf.sample(6)
    assert d["o"].shape == (6, 2, 3) and d["a"].shape == (6, 1) and d["r"].shape == (6,)
    for i in range(6):  # each sampled row is one whole transition
        k = int(d["r"][i])
        assert torch.equal(d["o"][i], torch.arange(6 * k, 6 * k + 6, dtype=torch.float32).view(2, 3))
    with pytest.raises(ValueError, match="share one dtype"):
        ReplayBuffer(4, {"x": ((1,), torch.float32), "i": ((1,), torch.int64)})
    with pytest.raises(ValueError, match="needs the fields"):
        buf.add(o=np.zeros((1, 2, 3)), a=np.zeros((1, 1)))


# --- learning on tiny envs with known optima ------------------------------------------------------

FAST = {
    "sac": {"batch_size": 64, "hidden": [64, 64], "learning_starts": 200, "buffer_size": 5000},
    "ddpg": {"batch_size": 64, "hidden": [64, 64], "learning_starts": 200, "buffer_size": 5000},
    "maddpg": {"batch_size": 64, "hidden": [64, 64], "learning_starts": 200, "buffer_size": 5000},
    "ppo": {"rollout_size": 256, "minibatch_size": 64, "lr": 3e-3},
    "trpo": {"rollout_size": 256, "max_kl": 0.05},
}


def _fit(
    tmp_path: Path, algo: str, env: str, steps: int, *, env_options: dict[str, Any] | None = None,
    eval_episodes: int = 100, **extra: object,
) -> float:  # fmt: skip
    """Train ``steps`` with the FAST settings (``extra`` overrides them); the final evaluation's return."""
    job = TrainSpec(
        env=env,
        algo=algo,
        steps=steps,
        out=tmp_path / f"{algo}_{env.replace(':', '_')}",
        overrides={**FAST[algo], **extra},
        env_options=env_options or {},
        eval_every=steps,
        eval_episodes=eval_episodes,
        tensorboard=False,
        progress=False,
    )
    ret = train(job)["eval_return"]
    assert ret is not None
    return float(ret)


@pytest.mark.parametrize(
    ("algo", "steps"), [("sac", 1000), ("ddpg", 1000), ("maddpg", 1000), ("ppo", 2048), ("trpo", 2048)]
)
def test_learns_continuous_bandit(tmp_path: Path, algo: str, steps: int) -> None:
    """Optimum 0, uniform random about -1.09."""
    assert _fit(tmp_path, algo, "toy:bandit", steps) > -0.25


@pytest.mark.parametrize("algo", ["ppo", "trpo"])
def test_learns_discrete_bandit(tmp_path: Path, algo: str) -> None:
    """Optimum 1, random 0.25."""
    assert _fit(tmp_path, algo, "toy:bandit-discrete", 3072) > 0.8


def test_continuous_only_algorithms_refuse_discrete_envs(tmp_path: Path) -> None:
    from policies.train import TrainError

    with pytest.raises(TrainError, match="needs continuous actions"):
        _fit(tmp_path, "sac", "toy:bandit-discrete", 10)


@pytest.mark.parametrize("n", [6, 10, 20])
def test_maddpg_trains_and_evaluates_at_swarm_sizes(tmp_path: Path, n: int) -> None:
    ret = _fit(tmp_path, "maddpg", "toy:signal", 120, env_options={"num_agents": n}, eval_episodes=3,
               batch_size=32, hidden=[32, 32], learning_starts=60, buffer_size=1000)  # fmt: skip
    assert np.isfinite(ret)


@pytest.mark.parametrize("critic", ["heads", "shared"])
def test_maddpg_single_agent_equals_ddpg(critic: str) -> None:
    """With N = 1 the centralised critic (either form) is DDPG's critic: the same seed gives the same actor."""
    from flightsim.envs.api import BatchStep
    from policies import ddpg, maddpg
    from policies.toy_envs import BanditEnv

    outs = []
    for mod in (ddpg, maddpg):
        env = BanditEnv(2, 1)
        cfg = mod.Config(batch_size=16, hidden=(16,), learning_starts=20, buffer_size=100, num_envs=2)
        if mod is maddpg:
            cfg = dataclasses.replace(cfg, critic=critic)
        ag = mod.Agent(env.spec, 2, 1, cfg, seed=5)
        obs = env.reset(seed=1)
        for _ in range(40):
            a = ag.act(obs, np.ones((2, 1), bool))
            st: BatchStep = env.step(a)
            ag.observe(obs, a, st, st.info["final_obs"])
            obs = st.obs
        outs.append(torch.cat([p.detach().flatten() for p in ag.actor.parameters()]))
    torch.testing.assert_close(outs[0], outs[1])


def _maddpg_on_bandit(steps: int, **overrides: object) -> Any:
    """A MADDPG of 2 agents after ``steps`` batched steps of a 2-copy bandit (an update per step)."""
    from flightsim.envs.api import BatchStep
    from policies import maddpg
    from policies.toy_envs import BanditEnv

    env = BanditEnv(2, 2)
    cfg = maddpg.Config(batch_size=16, hidden=(16,), learning_starts=20, buffer_size=200, num_envs=2, **overrides)
    ag = maddpg.Agent(env.spec, 2, 2, cfg, seed=5)
    obs = env.reset(seed=1)
    for _ in range(steps):
        a = ag.act(obs, np.ones((2, 2), bool))
        st: BatchStep = env.step(a)
        ag.observe(obs, a, st, st.info["final_obs"])
        obs = st.obs
    return ag


def test_maddpg_clips_gradients_and_regularises_the_pre_tanh_action() -> None:
    """The authors' code's two extras: the last step's gradients (kept on the parameters) have a
    global norm within grad_clip; a heavy actor_reg pulls every action to 0 (tanh of a pre-activation
    driven to 0), where without it the actor's actions on the bandit move away from 0."""
    from policies import maddpg

    with pytest.raises(ValueError, match="grad_clip and actor_reg"):
        maddpg.Config(grad_clip=-1.0).validate()
    ag = _maddpg_on_bandit(30, grad_clip=1e-3)
    for net in (ag.actor, ag.critic):
        norm = torch.linalg.vector_norm(torch.cat([p.grad.flatten() for p in net.parameters()]))
        assert 0 < float(norm) <= 1e-3 * (1 + 1e-5)
    probe = torch.from_numpy(np.random.default_rng(0).uniform(-1, 1, (256, 2)).astype(np.float32))
    regularised = _maddpg_on_bandit(150, actor_reg=100.0, actor_lr=1e-2)
    free_agent = _maddpg_on_bandit(150, actor_lr=1e-2)
    with torch.no_grad():
        reg, free = regularised.actor(probe).abs().mean(), free_agent.actor(probe).abs().mean()
    assert float(reg) < 0.02 < float(free), (float(reg), float(free))


def _maddpg(n: int, **overrides: object) -> Any:
    from flightsim.envs.api import SpaceSpec

    mod = algo_module("maddpg")
    cfg = dataclasses.replace(mod.Config(), hidden=(8,), batch_size=4, buffer_size=16, **overrides)
    return mod.Agent(SpaceSpec(env="toy:signal", obs_dim=2, act_dim=1, discrete=False), 1, n, cfg, seed=0)


def test_maddpg_shared_critic_puts_each_agent_first() -> None:
    """Q_i of the shared critic is its one network on agent i's rotated view: o_i, o_i+1, ..., then
    a_i, a_i+1, ... (indices mod N), by hand for N = 3."""
    ag = _maddpg(3, critic="shared")
    g = torch.Generator().manual_seed(0)
    obs, act = torch.randn(5, 3, 2, generator=g), torch.randn(5, 3, 1, generator=g)
    q = ag._q(ag.critic, obs, act, torch.ones(5, 3))
    assert q.shape == (5, 3)
    for i in range(3):
        order = [i, (i + 1) % 3, (i + 2) % 3]
        x = torch.cat([obs[:, order].reshape(5, -1), act[:, order].reshape(5, -1)], -1)
        torch.testing.assert_close(q[:, i], ag.critic(x)[0], rtol=0, atol=1e-6)


EVERYONE = torch.ones(2, 3)
"""Every agent present (batch 2, 3 agents)."""


@pytest.mark.parametrize("critic", ["heads", "shared", "pooled"])
def test_maddpg_per_agent_actor_loss_moves_only_own_action(critic: str) -> None:
    """'per_agent': agent i's Q in the actor loss takes the actor's action for agent i only, so
    dQ_i/da_pi_j = 0 for j != i (and not 0 for j = i); 'joint' couples them."""
    g = torch.Generator().manual_seed(1)
    obs, act = torch.randn(2, 3, 2, generator=g), torch.randn(2, 3, 1, generator=g)
    a_pi = torch.randn(2, 3, 1, generator=g)
    for mode in ("per_agent", "joint"):
        q_pi = _maddpg(3, critic=critic, actor_update=mode)._q_pi
        jac = torch.autograd.functional.jacobian(lambda a, f=q_pi: f(obs, act, a, EVERYONE), a_pi)  # (2, 3, 2, 3, 1)
        per_agent = jac[:, :, :, :, 0].diagonal(dim1=0, dim2=2).permute(2, 0, 1)  # (batch, Q_i, a_j)
        off = per_agent * (1.0 - torch.eye(3))
        assert (per_agent.diagonal(dim1=1, dim2=2).abs() > 0).all()
        if mode == "per_agent":
            assert off.abs().max() == 0.0
        else:
            assert off.abs().max() > 1e-6


def test_maddpg_pooled_critic_is_one_function_of_own_input_and_the_others_mean() -> None:
    """Q_i = head(o_i, a_i, mean_{j != i present} enc(o_j, a_j)), by hand; an absent agent changes
    nobody's value, the others' order does not matter, and the same weights take any swarm size."""
    ag = _maddpg(3, critic="pooled")
    c = ag.critic
    g = torch.Generator().manual_seed(2)
    obs, act = torch.randn(4, 3, 2, generator=g), torch.randn(4, 3, 1, generator=g)
    present = torch.tensor([[1.0, 1.0, 1.0]] * 3 + [[1.0, 1.0, 0.0]])
    q = ag._q(c, obs, act, present)
    x = torch.cat([obs, act], -1)
    e = torch.relu(c.enc(x))
    for b in range(4):
        for i in range(3):
            others = [j for j in range(3) if j != i and present[b, j] > 0]
            pooled = e[b, others].mean(0)
            want = c.head(torch.cat([x[b, i], pooled]))[0]
            torch.testing.assert_close(q[b, i], want, rtol=0, atol=1e-6)
    # the absent agent 2 of row 3: its observation does not reach the others
    obs2 = obs.clone()
    obs2[3, 2] += 5.0
    torch.testing.assert_close(ag._q(c, obs2, act, present)[3, :2], q[3, :2])
    # permuting the others leaves agent 0's value
    perm = [0, 2, 1]
    torch.testing.assert_close(ag._q(c, obs[:3, perm], act[:3, perm], present[:3])[:, 0], q[:3, 0])
    # any swarm size: 5 agents through the same weights
    assert ag._q(c, torch.randn(2, 5, 2), torch.randn(2, 5, 1), torch.ones(2, 5)).shape == (2, 5)


def test_maddpg_pooled_critic_trains_on_procedural_p2d_worlds(tmp_path: Path) -> None:
    """One MADDPG run with the pooled critic on worlds of 6 to 20 UAVs (a fixed-N critic cannot)."""
    ret = _fit(tmp_path, "maddpg", "p2d", 300, env_options={"worlds": "procedural"}, eval_episodes=1,
               batch_size=16, hidden=[32, 32], learning_starts=100, buffer_size=2000, critic="pooled",
               num_envs=2)  # fmt: skip
    assert np.isfinite(ret)


@pytest.mark.parametrize("ent_coef", [0.0, 0.01])
def test_trpo_entropy_bonus_is_the_only_push_when_advantages_vanish(ent_coef: float) -> None:
    """Zero advantages leave TRPO's plain surrogate flat: no step. With an entropy bonus the surrogate's
    gradient is d(entropy)/d(log_std) alone, so the step widens the Gaussian and leaves its mean."""
    from flightsim.envs.api import SpaceSpec
    from policies.buffers import RolloutBatch

    mod = algo_module("trpo")
    cfg = dataclasses.replace(mod.Config(), ent_coef=ent_coef, rollout_size=64, hidden=(16, 16))
    agent = mod.Agent(SpaceSpec(env="toy:bandit", obs_dim=2, act_dim=2, discrete=False), 1, 1, cfg, seed=0)
    obs = torch.randn(64, 2, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        mean0, log_std0 = (t.clone() for t in agent.actor.dist_params(obs))
        act = mean0 + torch.exp(log_std0) * torch.randn(64, 2, generator=torch.Generator().manual_seed(2))
        logp, _ = agent.actor.log_prob(obs, act)
    agent.update(RolloutBatch(obs, act, logp, torch.zeros(64), torch.zeros(64)))
    with torch.no_grad():
        mean1, log_std1 = agent.actor.dist_params(obs)
    torch.testing.assert_close(mean1, mean0)
    if ent_coef == 0.0:
        torch.testing.assert_close(log_std1, log_std0)
    else:
        assert (log_std1 > log_std0 + 1e-3).all()
