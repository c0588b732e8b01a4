"""Networks shared by the algorithms: MLPs, actors, critics, observation normalisation, target updates.

Shapes: ``obs`` is (M, obs_dim) float32 for any number M of agent observations (the swarm is
flattened: one shared policy acts for every UAV). Continuous actions are (M, act_dim) in [-1, 1];
discrete actions (M, act_dim) int64 in [0, n_choices). Log-probabilities and values are (M,).

Distributions are written out by hand (no ``torch.distributions``) because their per-call
validation and object construction cost more than the maths at these network sizes.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from typing import Protocol

import torch
from torch import Tensor, nn

from flightsim.envs.api import SpaceSpec

LOG_2PI = math.log(2.0 * math.pi)

ACTIVATIONS: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}


def activation_layer(name: str) -> nn.Module:
    """The activation module ``name``; ReLU in place, which is exact and saves one (M, width) buffer
    per layer: it always follows a matmul, whose backward does not need the overwritten output."""
    return nn.ReLU(inplace=True) if name == "relu" else ACTIVATIONS[name]()


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int, activation: str = "relu") -> nn.Sequential:
    """Linear layers with ``activation`` between them (none after the last)."""
    layers: list[nn.Module] = []
    d = in_dim
    for h in hidden:
        layers += [nn.Linear(d, h), activation_layer(activation)]
        d = h
    layers.append(nn.Linear(d, out_dim))
    return nn.Sequential(*layers)


def orthogonal_init(module: nn.Module, gain: float = math.sqrt(2.0), last_gain: float = 0.01) -> None:
    """Orthogonal weights, zero biases; a small gain on the last layer (PPO/TRPO practice)."""
    linears = [m for m in module.modules() if isinstance(m, nn.Linear)]
    for i, m in enumerate(linears):
        nn.init.orthogonal_(m.weight, gain=last_gain if i == len(linears) - 1 else gain)
        nn.init.zeros_(m.bias)


class ObsNorm(nn.Module):
    """Running mean/variance normalisation of observations, clipped to +-``clip``.

    The statistics are buffers, so they travel in checkpoints and are baked into the ONNX export.
    """

    mean: Tensor
    var: Tensor
    count: Tensor

    def __init__(self, dim: int, clip: float = 10.0, enabled: bool = True) -> None:
        super().__init__()
        self.enabled = enabled
        self.clip = clip
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("var", torch.ones(dim))
        self.register_buffer("count", torch.tensor(1e-4, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: Tensor) -> None:
        """Fold a batch (M, dim) into the statistics (Chan et al. parallel update)."""
        if not self.enabled or x.shape[0] == 0:
            return
        bm = x.mean(0)
        bv = x.var(0, unbiased=False)
        n = x.shape[0]
        tot = self.count + n
        delta = bm - self.mean
        self.mean += delta * (n / tot).float()
        m2 = self.var * self.count.float() + bv * n + delta.square() * (self.count * n / tot).float()
        self.var.copy_(m2 / tot.float())
        self.count.copy_(tot)

    def forward(self, x: Tensor) -> Tensor:
        if not self.enabled:
            return x
        return ((x - self.mean) / torch.sqrt(self.var + 1e-8)).clamp(-self.clip, self.clip)


class DeterministicActor(nn.Module):
    """DDPG/MADDPG actor: obs (M, obs_dim) -> action (M, act_dim) in [-1, 1] (tanh)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int], activation: str = "relu") -> None:
        super().__init__()
        self.net = mlp(obs_dim, hidden, act_dim, activation)

    def forward(self, obs: Tensor) -> Tensor:
        return torch.tanh(self.net(obs))


class SquashedGaussianActor(nn.Module):
    """SAC actor: a Gaussian squashed by tanh. ``sample`` -> (action (M, act_dim), log-prob (M,))."""

    LOG_STD_MIN = -20.0
    LOG_STD_MAX = 2.0

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int], activation: str = "relu") -> None:
        super().__init__()
        self.trunk = mlp(obs_dim, hidden[:-1], hidden[-1], activation)
        self.act = activation_layer(activation)
        self.head = nn.Linear(hidden[-1], 2 * act_dim)
        self.act_dim = act_dim

    def _mean_log_std(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        out = self.head(self.act(self.trunk(obs)))
        mean, log_std = out.split(self.act_dim, dim=-1)
        return mean, log_std.clamp(self.LOG_STD_MIN, self.LOG_STD_MAX)

    def sample(self, obs: Tensor, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        mean, log_std = self._mean_log_std(obs)
        std = log_std.exp()
        eps = torch.randn(mean.shape, generator=generator, dtype=mean.dtype)
        u = mean + std * eps
        a = torch.tanh(u)
        # log N(u) - sum log(1 - tanh(u)^2), the latter in the stable softplus form
        logp = (-0.5 * eps.square() - log_std - 0.5 * LOG_2PI).sum(-1)
        logp = logp - (2.0 * (math.log(2.0) - u - nn.functional.softplus(-2.0 * u))).sum(-1)
        return a, logp

    def forward(self, obs: Tensor) -> Tensor:
        """Deterministic action tanh(mean) (M, act_dim)."""
        return torch.tanh(self._mean_log_std(obs)[0])


class GaussianActor(nn.Module):
    """PPO/TRPO continuous actor: N(mean(obs), exp(log_std)) with a state-independent log_std.

    Samples are not squashed; the training loop clips them to [-1, 1] before the env sees them
    (log-probs are of the unclipped sample, as in SB3/CleanRL). ``forward`` is the clipped mean.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: Sequence[int],
        activation: str = "tanh",
        log_std_init: float = 0.0,
        obs_norm: bool = False,
    ) -> None:
        super().__init__()
        self.norm = ObsNorm(obs_dim, enabled=obs_norm)
        self.mu = mlp(obs_dim, hidden, act_dim, activation)
        orthogonal_init(self.mu)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(log_std_init)))

    def dist_params(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """(mean (M, act_dim), log_std (act_dim,))."""
        return self.mu(self.norm(obs)), self.log_std

    def sample(self, obs: Tensor, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        mean, log_std = self.dist_params(obs)
        eps = torch.randn(mean.shape, generator=generator, dtype=mean.dtype)
        a = mean + log_std.exp() * eps
        logp = (-0.5 * eps.square() - log_std - 0.5 * LOG_2PI).sum(-1)
        return a, logp

    def log_prob(self, obs: Tensor, actions: Tensor) -> tuple[Tensor, Tensor]:
        """(log-prob (M,), entropy (M,)) of ``actions`` (M, act_dim)."""
        mean, log_std = self.dist_params(obs)
        z = (actions - mean) * torch.exp(-log_std)
        logp = (-0.5 * z.square() - log_std - 0.5 * LOG_2PI).sum(-1)
        ent = (0.5 + 0.5 * LOG_2PI + log_std).sum(-1).expand(mean.shape[0])
        return logp, ent

    def kl(self, obs: Tensor, old_mean: Tensor, old_log_std: Tensor) -> Tensor:
        """Mean KL(old || new) over the batch (for TRPO)."""
        mean, log_std = self.dist_params(obs)
        var, old_var = (2 * log_std).exp(), (2 * old_log_std).exp()
        kl = log_std - old_log_std + (old_var + (old_mean - mean).square()) / (2 * var) - 0.5
        return kl.sum(-1).mean()

    def forward(self, obs: Tensor) -> Tensor:
        return self.mu(self.norm(obs)).clamp(-1.0, 1.0)


class CategoricalActor(nn.Module):
    """PPO/TRPO discrete actor: ``act_dim`` independent categoricals of ``n_choices`` (multi-discrete).

    Actions (M, act_dim) int64. ``forward`` is the argmax per component.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        n_choices: int,
        hidden: Sequence[int],
        activation: str = "tanh",
        obs_norm: bool = False,
    ) -> None:
        super().__init__()
        self.norm = ObsNorm(obs_dim, enabled=obs_norm)
        self.act_dim, self.n_choices = act_dim, n_choices
        self.logits_net = mlp(obs_dim, hidden, act_dim * n_choices, activation)
        orthogonal_init(self.logits_net)

    def logits(self, obs: Tensor) -> Tensor:
        """Normalised log-probabilities (M, act_dim, n_choices)."""
        raw = self.logits_net(self.norm(obs)).view(-1, self.act_dim, self.n_choices)
        return raw - raw.logsumexp(-1, keepdim=True)

    def sample(self, obs: Tensor, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        lp = self.logits(obs)
        a = torch.multinomial(lp.exp().view(-1, self.n_choices), 1, generator=generator).view(-1, self.act_dim)
        return a, lp.gather(-1, a.unsqueeze(-1)).squeeze(-1).sum(-1)

    def log_prob(self, obs: Tensor, actions: Tensor) -> tuple[Tensor, Tensor]:
        lp = self.logits(obs)
        logp = lp.gather(-1, actions.long().unsqueeze(-1)).squeeze(-1).sum(-1)
        ent = -(lp.exp() * lp).sum(-1).sum(-1)
        return logp, ent

    def kl(self, obs: Tensor, old_logits: Tensor) -> Tensor:
        lp = self.logits(obs)
        return (old_logits.exp() * (old_logits - lp)).sum(-1).sum(-1).mean()

    def forward(self, obs: Tensor) -> Tensor:
        return self.logits(obs).argmax(-1)


class QEnsemble(nn.Module):
    """K independent Q(obs, act) MLPs evaluated as one batched matmul chain.

    Input (M, obs_dim + act_dim) -> (K, M). Batching the twin critics of SAC saves half the
    kernel launches of two separate MLPs, which dominates at batch 256 on one CPU thread.
    """

    def __init__(self, in_dim: int, hidden: Sequence[int], k: int = 2, activation: str = "relu") -> None:
        super().__init__()
        dims = [in_dim, *hidden, 1]
        self.k = k
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for d_in, d_out in zip(dims[:-1], dims[1:], strict=True):
            w = torch.empty(k, d_in, d_out)
            b = torch.empty(k, 1, d_out)
            bound = 1.0 / math.sqrt(d_in)  # nn.Linear's default init, per member
            nn.init.uniform_(w, -bound, bound)
            nn.init.uniform_(b, -bound, bound)
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(b))
        self.act = activation_layer(activation)

    def forward(self, x: Tensor) -> Tensor:
        h = x.unsqueeze(0).expand(self.k, *x.shape) if x.dim() == 2 else x
        n = len(self.weights)
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = torch.baddbmm(b, h, w)
            if i < n - 1:
                h = self.act(h)
        return h.squeeze(-1)


class VCritic(nn.Module):
    """State value: obs (M, obs_dim) -> (M,)."""

    def __init__(
        self, obs_dim: int, hidden: Sequence[int], activation: str = "tanh", obs_norm: ObsNorm | None = None
    ) -> None:
        super().__init__()
        self.net = mlp(obs_dim, hidden, 1, activation)
        orthogonal_init(self.net, last_gain=1.0)
        # shares the actor's normaliser (not registered twice: held outside the module tree)
        self._norm = [obs_norm] if obs_norm is not None else []

    def forward(self, obs: Tensor) -> Tensor:
        if self._norm:
            obs = self._norm[0](obs)
        return self.net(obs).squeeze(-1)


class ActorCriticConfig(Protocol):
    """The config fields :func:`actor_critic` reads (PPO and TRPO have them)."""

    hidden: tuple[int, ...]
    activation: str
    log_std_init: float
    obs_norm: bool


def actor_critic(spec: SpaceSpec, cfg: ActorCriticConfig) -> tuple[GaussianActor | CategoricalActor, VCritic]:
    """The on-policy pair (PPO, TRPO): a Gaussian (continuous) or categorical (discrete) actor for
    ``spec`` and a V critic sharing its ObsNorm.

    Built actor first, so that a seed gives the same initial weights.
    """
    od, ad = spec.obs_dim, spec.act_dim
    actor: GaussianActor | CategoricalActor
    if spec.discrete:
        actor = CategoricalActor(od, ad, spec.n_choices, cfg.hidden, cfg.activation, cfg.obs_norm)
    else:
        actor = GaussianActor(od, ad, cfg.hidden, cfg.activation, cfg.log_std_init, cfg.obs_norm)
    return actor, VCritic(od, cfg.hidden, cfg.activation, obs_norm=actor.norm)


def std_stats(actor: nn.Module) -> dict[str, float]:
    """``{"train/std": mean exp(log_std)}`` for a Gaussian actor, ``{}`` otherwise (for the logs)."""
    if isinstance(actor, GaussianActor):
        return {"train/std": float(actor.log_std.detach().exp().mean())}
    return {}


def optimize(
    opt: torch.optim.Optimizer, loss: Tensor, clip: float = 0.0, params: Iterable[Tensor] | None = None
) -> None:
    """One optimiser step on ``loss``: drop old gradients, backprop, clip the global norm (``clip`` > 0,
    over ``params``), step."""
    opt.zero_grad(set_to_none=True)
    loss.backward()
    if clip > 0:
        assert params is not None
        nn.utils.clip_grad_norm_(params, clip, foreach=True)
    opt.step()


@contextmanager
def frozen(module: nn.Module) -> Iterator[None]:
    """Parameters of ``module`` need no gradient inside the block (the actor loss backprops through the
    critic into the action, not into the critic's weights)."""
    set_requires_grad(module, False)
    try:
        yield
    finally:
        set_requires_grad(module, True)


@torch.no_grad()
def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """Polyak averaging: target <- (1 - tau) target + tau source, in place (one fused call)."""
    tp: list[Tensor] = list(target.parameters())
    sp: list[Tensor] = list(source.parameters())
    torch._foreach_lerp_(tp, sp, tau)
    for tb, sb in zip(target.buffers(), source.buffers(), strict=True):
        tb.copy_(sb)


def set_requires_grad(module: nn.Module, flag: bool) -> None:
    """Freeze/unfreeze parameters (the actor loss needs gradients through the critic, not of it)."""
    for p in module.parameters():
        p.requires_grad_(flag)
