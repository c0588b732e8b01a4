"""A single-agent Gymnasium view of any of our PettingZoo ParallelEnvs.

One agent (the learner) is exposed as a ``gymnasium.Env``. If the ParallelEnv has other agents,
they act by a fixed ``others_policy(agent, obs) -> action`` (for instance a trained policy or
"fly straight"); the episode ends when the learner's does. So ``SingleAgentEnv(make("p2d",
scenario=..., count=1))`` is a plain single-UAV task, and ``SingleAgentEnv(make("p2d", ...),
others_policy=...)`` trains UAV 0 among scripted companions.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium
from pettingzoo import ParallelEnv

OthersPolicy = Callable[[str, Any], Any]
"""(agent name, its observation) -> its action."""


class SingleAgentEnv(gymnasium.Env):  # type: ignore[misc]
    """The learner agent of a ParallelEnv as a Gymnasium Env (spaces are the learner's).

    env: the ParallelEnv (this wrapper owns it: ``close`` closes it). agent: the learner (default the
    first possible agent). others_policy: required when the env has more than one possible agent.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, env: ParallelEnv, agent: str | None = None, others_policy: OthersPolicy | None = None) -> None:
        self.env = env
        self.agent = agent if agent is not None else env.possible_agents[0]
        if self.agent not in env.possible_agents:
            raise ValueError(f"unknown agent {self.agent!r}; expected one of {env.possible_agents}")
        if len(env.possible_agents) > 1 and others_policy is None:
            raise ValueError(
                f"the env has {len(env.possible_agents)} agents: give others_policy for the ones that do not learn"
            )
        self.others_policy = others_policy
        self.observation_space = env.observation_space(self.agent)
        self.action_space = env.action_space(self.agent)
        self.render_mode = None
        self._obs: dict[str, Any] = {}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        super().reset(seed=seed)
        obs, infos = self.env.reset(seed=seed, options=options)
        self._obs = obs
        return obs[self.agent], infos.get(self.agent, {})

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if self.agent not in self.env.agents:
            raise RuntimeError("step() after the learner's episode ended; call reset()")
        actions = {self.agent: action}
        if self.others_policy is not None:
            for a in self.env.agents:
                if a != self.agent:
                    actions[a] = self.others_policy(a, self._obs[a])
        obs, rew, term, trunc, infos = self.env.step(actions)
        self._obs = {**self._obs, **obs}
        return (
            obs[self.agent],
            float(rew[self.agent]),
            bool(term[self.agent]),
            bool(trunc[self.agent]),
            infos.get(self.agent, {}),
        )

    def close(self) -> None:
        self.env.close()
