"""Small deterministic environments for rollout and TRPO tests."""

from __future__ import annotations

import gymnasium as gym
import numpy as np


class CountingEnv(gym.Env):
    """Observation ``[t, episode_id]``; reward ``t + 1``; length and ending set by the seed.

    An episode reset with seed ``s`` lasts ``2 + s % 5`` steps; it *terminates* when ``s`` is
    even and is *truncated* (by the environment itself) when ``s`` is odd. The action is
    ignored, but its first component is recorded in ``self.actions_seen``.
    """

    def __init__(self):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.t = 0
        self.episode_id = -1.0
        self.length = 0
        self.terminates = False
        self.actions_seen: list[float] = []

    def _obs(self):
        return np.array([self.t, self.episode_id], dtype=np.float64)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        s = 0 if seed is None else int(seed)
        self.t = 0
        self.episode_id = float(s)
        self.length = 2 + s % 5
        self.terminates = s % 2 == 0
        return self._obs(), {}

    def step(self, action):
        self.actions_seen.append(float(np.asarray(action)[0]))
        self.t += 1
        reward = float(self.t)
        done = self.t >= self.length
        return self._obs(), reward, done and self.terminates, done and not self.terminates, {}


class TargetEnv(gym.Env):
    """Continuous control toy: move the action to a target shown in the observation.

    Observation: a target ``g`` in ``[-0.8, 0.8]^2`` (fixed per episode) plus the time
    fraction. Reward ``-|a - g|^2``. Episodes are truncated after 16 steps. The optimal
    return is 0; a policy that outputs 0 gets about ``-16 * 0.43``.
    """

    horizon = 16

    def __init__(self):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (3,), np.float64)
        self.action_space = gym.spaces.Box(-2.0, 2.0, (2,), np.float32)
        self.goal = np.zeros(2)
        self.t = 0

    def _obs(self):
        return np.array([*self.goal, self.t / self.horizon], dtype=np.float64)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.goal = self.np_random.uniform(-0.8, 0.8, size=2)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        a = np.asarray(action, dtype=np.float64)
        reward = -float(np.sum((a - self.goal) ** 2))
        self.t += 1
        return self._obs(), reward, False, self.t >= self.horizon, {}
