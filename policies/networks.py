"""Networks shared by the algorithms: MLPs, actors, critics, observation normalisation, target updates.

Shapes: ``obs`` is (M, obs_dim) float32 for any number M of agent observations (the swarm is
flattened: one shared policy acts for every UAV). Continuous actions are (M, act_dim) in [-1, 1];
discrete actions (M, act_dim) int64 in [0, n_choices). Log-probabilities and values are (M,).

Distributions are written out by hand (no ``torch.distributions``) because their per-call
validation and object construction cost more than the maths at these network sizes.

Acting runs the same functions in numpy (the ``*_numpy`` methods, on numpy views of the
parameters, so always current): for one observation a torch op costs several microseconds of
dispatch and a numpy op about one, which made acting a third of PPO's and TRPO's time per env
step. Random draws still come from the torch generators, in the same order. The numpy forward
equals the torch one up to float32 rounding (tests/test_policies.py checks both agree).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any, Protocol

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor, nn

from flightsim.envs.api import SpaceSpec

LOG_2PI = math.log(2.0 * math.pi)

ACTIVATIONS: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}


def activation_layer(name: str) -> nn.Module:
    """The activation module ``name``; ReLU in place, which is exact and saves one (M, width) buffer
    per layer: it always follows a matmul, whose backward does not need the overwritten output."""
    return nn.ReLU(inplace=True) if name == "relu" else ACTIVATIONS[name]()


NUMPY_ACTIVATIONS: dict[type[nn.Module], Any] = {
    nn.ReLU: lambda x: np.maximum(x, 0.0),
    nn.Tanh: np.tanh,
    nn.ELU: lambda x: np.where(x > 0.0, x, np.expm1(x)),
}


def as_numpy(t: Tensor) -> NDArray[Any]:
    """A numpy view of a parameter or buffer (shared memory: in-place updates show through)."""
    return t.numpy(force=True)


def layer_numpy(layer: nn.Module, x: NDArray[np.float32]) -> NDArray[np.float32]:
    """``layer(x)`` in numpy for an ``nn.Linear`` or an activation of :data:`NUMPY_ACTIVATIONS`."""
    if isinstance(layer, nn.Linear):
        out: NDArray[np.float32] = x @ as_numpy(layer.weight).T + as_numpy(layer.bias)
        return out
    return NUMPY_ACTIVATIONS[type(layer)](x)  # type: ignore[no-any-return]


class MLP(nn.Sequential):
    """``nn.Sequential`` of Linear layers and activations whose forward calls each layer's
    ``forward`` directly, skipping ``nn.Module.__call__`` (hook dispatch): the same ops, so the same
    numbers, for less Python per layer, which counts in PPO's 64-row minibatches. State-dict keys
    and ONNX export are those of ``nn.Sequential``; ``forward_numpy`` is the acting path."""

    def forward(self, x: Tensor) -> Tensor:
        for layer in self:
            x = layer.forward(x)
        return x

    def forward_numpy(self, x: NDArray[np.float32]) -> NDArray[np.float32]:
        """``forward`` in numpy (float32; see the module docstring)."""
        for layer, weights in zip(self, self._numpy_weights(), strict=True):
            x = NUMPY_ACTIVATIONS[type(layer)](x) if weights is None else np.dot(x, weights[0]) + weights[1]
        return x

    def _numpy_weights(self) -> list[tuple[NDArray[Any], NDArray[Any]] | None]:
        """Per layer, numpy views (weight.T, bias) of a Linear's parameters, None for an activation.

        Cached, and rebuilt when a parameter's storage is not the one viewed (a deepcopy, ``p.data =
        ...``, a new Parameter): the views keep their storage alive, so an address seen again is the
        same storage."""
        key = [p.data_ptr() for layer in self for p in layer._parameters.values() if p is not None]
        cache = self.__dict__.get("_numpy_cache")
        if cache is None or cache[0] != key:
            views = [
                (as_numpy(layer.weight).T, as_numpy(layer.bias)) if isinstance(layer, nn.Linear) else None
                for layer in self
            ]
            cache = self.__dict__["_numpy_cache"] = (key, views)
        return cache[1]  # type: ignore[no-any-return]


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int, activation: str = "relu") -> MLP:
    """Linear layers with ``activation`` between them (none after the last)."""
    layers: list[nn.Module] = []
    d = in_dim
    for h in hidden:
        layers += [nn.Linear(d, h), activation_layer(activation)]
        d = h
    layers.append(nn.Linear(d, out_dim))
    return MLP(*layers)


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

    def update(self, x: Tensor) -> None:
        """Fold a batch (M, dim) into the statistics (Chan et al. parallel update)."""
        if self.enabled and x.shape[0] > 0:
            with torch.no_grad():
                self._update(x)

    def _update(self, x: Tensor) -> None:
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

    def forward_numpy(self, x: NDArray[np.float32]) -> NDArray[np.float32]:
        if not self.enabled:
            return x
        z = (x - as_numpy(self.mean)) / np.sqrt(as_numpy(self.var) + 1e-8)
        return np.minimum(np.maximum(z, -self.clip), self.clip)  # type: ignore[no-any-return]


class DeterministicActor(nn.Module):
    """DDPG/MADDPG actor: obs (M, obs_dim) -> action (M, act_dim) in [-1, 1] (tanh)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int], activation: str = "relu") -> None:
        super().__init__()
        self.net = mlp(obs_dim, hidden, act_dim, activation)

    def forward(self, obs: Tensor) -> Tensor:
        return torch.tanh(self.net(obs))

    def forward_numpy(self, obs: NDArray[np.float32]) -> NDArray[np.float32]:
        return np.tanh(self.net.forward_numpy(obs))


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
        out = self.head.forward(self.act.forward(self.trunk(obs)))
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

    def sample_action_numpy(
        self, obs: NDArray[np.float32], generator: torch.Generator | None = None
    ) -> NDArray[np.float32]:
        """The action of :meth:`sample` (the same random draw) in numpy, without its log-prob (acting)."""
        out = layer_numpy(self.head, layer_numpy(self.act, self.trunk.forward_numpy(obs)))
        mean = out[:, : self.act_dim]
        log_std = np.minimum(np.maximum(out[:, self.act_dim :], self.LOG_STD_MIN), self.LOG_STD_MAX)
        eps = torch.randn(mean.shape, generator=generator).numpy()
        return np.tanh(mean + np.exp(log_std) * eps)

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

    def sample_numpy(
        self, obs: NDArray[np.float32], generator: torch.Generator | None = None
    ) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """:meth:`sample` in numpy (the same random draw), for acting."""
        mean = self.mu.forward_numpy(self.norm.forward_numpy(obs))
        log_std = as_numpy(self.log_std)
        eps = torch.randn(mean.shape, generator=generator).numpy()
        a = mean + np.exp(log_std) * eps
        logp = (-0.5 * np.square(eps) - log_std - 0.5 * LOG_2PI).sum(-1)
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

    def sample_numpy(
        self, obs: NDArray[np.float32], generator: torch.Generator | None = None
    ) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
        """:meth:`sample` in numpy (the same random draw), for acting."""
        raw = self.logits_net.forward_numpy(self.norm.forward_numpy(obs)).reshape(-1, self.act_dim, self.n_choices)
        top = raw.max(-1, keepdims=True)
        lp = raw - (top + np.log(np.exp(raw - top).sum(-1, keepdims=True)))  # log-softmax
        probs = torch.from_numpy(np.exp(lp)).view(-1, self.n_choices)
        a = torch.multinomial(probs, 1, generator=generator).view(-1, self.act_dim).numpy()
        return a, np.take_along_axis(lp, a[..., None], -1)[..., 0].sum(-1)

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
    """K independent Q(obs, act) MLPs (SAC's twin critics: K = 2): input (M, in_dim) -> (K, M),
    or (K, M, out_dim) when ``out_dim`` > 1 (MADDPG's one output per agent).

    The members are plain ``nn.Linear`` chains run one after the other. Stacking them into one
    batched matmul chain (``torch.baddbmm`` over (K, d_in, d_out) weights) was measured slower on
    one CPU thread: the output layer becomes a batched matrix-vector product, for which
    ``bmm`` is ~20x slower than ``addmm``, and the (K, M, width) activations of two members
    spill out of L2 in the elementwise ops, while the matmul FLOPs are the same either way.
    """

    def __init__(
        self, in_dim: int, hidden: Sequence[int], k: int = 2, activation: str = "relu", out_dim: int = 1
    ) -> None:
        super().__init__()
        self.k, self.out_dim = k, out_dim
        self.members = nn.ModuleList(mlp(in_dim, hidden, out_dim, activation) for _ in range(k))

    def forward(self, x: Tensor) -> Tensor:
        qs = [m(x) for m in self.members]
        q = qs[0].unsqueeze(0) if self.k == 1 else torch.stack(qs)
        return q.squeeze(-1) if self.out_dim == 1 else q


class PooledQ(nn.Module):
    """A centralised Q over any number of agents (MADDPG's ``critic = "pooled"``): agent i's value
    Q_i = head(o_i, a_i, mean over the other present agents j of enc(o_j, a_j)).

    obs (M, N, obs_dim), act (M, N, act_dim), present (M, N) 0/1 -> (M, N); an agent with no other
    present agent pools zeros. Shared weights for every agent and every swarm size: one run trains
    on worlds of 6 to 20 UAVs, and its cost grows as N, not N^2 (the rotated joint input of the
    ``shared`` form is N rows of N (obs_dim + act_dim) values per sample). A mean (not a sum) keeps the
    pooled scale independent of N. The joint-input forms' per-agent ordering is lost: the others
    are a set, which is what a homogeneous swarm is.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int], embed: int = 128) -> None:
        super().__init__()
        self.enc = mlp(obs_dim + act_dim, (embed,), embed)
        self.head = mlp(obs_dim + act_dim + embed, hidden, 1)

    def pool(self, x: Tensor, present: Tensor) -> Tensor:
        """Mean of the others' embeddings: x (M, N, obs+act), present (M, N) -> (M, N, embed)."""
        e = torch.relu(self.enc(x)) * present.unsqueeze(-1)
        total = e.sum(1, keepdim=True) - e  # everyone else's
        count = (present.sum(1, keepdim=True) - present).clamp_min(1.0).unsqueeze(-1)
        return total / count

    def forward(self, obs: Tensor, act: Tensor, present: Tensor, own_act: Tensor | None = None) -> Tensor:
        """Q (M, N); ``own_act`` (M, N, act_dim), when given, replaces each agent's own action in its
        head only (the others' pooled actions stay ``act``: MADDPG's per-agent actor update)."""
        pooled = self.pool(torch.cat([obs, act], -1), present)
        mine = act if own_act is None else own_act
        out: Tensor = self.head(torch.cat([obs, mine, pooled], -1))
        return out.squeeze(-1)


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

    def forward_numpy(self, obs: NDArray[np.float32]) -> NDArray[np.float32]:
        if self._norm:
            obs = self._norm[0].forward_numpy(obs)
        return self.net.forward_numpy(obs)[:, 0]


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
        clip_grad_norm(params, clip)
    opt.step()


class FlatParameters:
    """The parameters of ``modules``, rebound as views of one flat Parameter ``flat``.

    An optimiser over ``[flat]`` then updates every layer with one fused kernel, and clipping the
    global gradient norm is one norm: torch.optim's and clip_grad_norm_'s per-tensor Python cost
    more than their arithmetic at PPO's sizes (a dozen tensors, minibatches of 64). The layers keep
    their own Parameters (views), so modules, state dicts and export are unchanged; the maths is
    the same per element (the global norm is summed in another order). Build the optimiser after.
    """

    def __init__(self, modules: Sequence[nn.Module]) -> None:
        slots: list[tuple[nn.Module, str, nn.Parameter]] = []
        seen: set[int] = set()
        for module in modules:
            for owner in module.modules():
                for name, p in owner._parameters.items():
                    if p is not None and id(p) not in seen:
                        seen.add(id(p))
                        slots.append((owner, name, p))
        self.flat = nn.Parameter(torch.cat([p.detach().reshape(-1) for _, _, p in slots]))
        self.params: list[nn.Parameter] = []
        i = 0
        for owner, name, p in slots:
            view = nn.Parameter(self.flat.data[i : i + p.numel()].view_as(p), requires_grad=p.requires_grad)
            setattr(owner, name, view)
            self.params.append(view)
            i += p.numel()

    def optimize(self, opt: torch.optim.Optimizer, loss: Tensor, clip: float = 0.0) -> None:
        """:func:`optimize` for an optimiser over ``[self.flat]``: backprop into the layers' own
        gradients, gather them into ``flat.grad``, clip its norm (``clip`` > 0), step."""
        for p in self.params:
            p.grad = None
        loss.backward()
        grad = torch.cat([p.grad.reshape(-1) if p.grad is not None else p.new_zeros(p.numel()) for p in self.params])
        if clip > 0:
            grad.mul_(torch.clamp(clip / (torch.linalg.vector_norm(grad) + 1e-6), max=1.0))
        self.flat.grad = grad
        opt.step()


@torch.no_grad()
def clip_grad_norm(params: Iterable[Tensor], max_norm: float) -> None:
    """``nn.utils.clip_grad_norm_(params, max_norm, foreach=True)`` for CPU float32 parameters: the
    same three ops (so the same numbers) without its per-call grouping of tensors by device and
    dtype, which cost as much as the ops at PPO's sizes."""
    grads = [p.grad for p in params if p.grad is not None]
    if grads:
        total = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))
        torch._foreach_mul_(grads, torch.clamp(max_norm / (total + 1e-6), max=1.0))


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
