"""Look-ahead value of an action: k steps of the real dynamics from the clean state, then the critic.

A briefly trained critic can rank actions wrongly (on a 2e4-step Hopper VQ agent the action of lowest
min Q often gives a longer episode). An attacker that knows the environment can check its critic: from the
clean state s take the action a, let the agent act for k - 1 more steps in a copy of the environment
(unattacked, or on states a continuation attack perturbs), and score sum_{t<k} gamma^t r_t + gamma^k
min_i Q_i(s_k, a_k), with no tail after a termination: the k-step estimate of the value of a, then the agent
(or the continuation attack) as it goes on. Unattacked after a, the judge ranks by what the agent loses in
k steps if left alone (on Hopper: it prefers slowing the hopper down, which makes it fall later); attacked
after a, by what a followed by that attack costs (the one-step improvement of the continuation attack, as
in rollout algorithms). The copy is set from
the observation, so this needs an environment whose observation holds its simulator state (MuJoCo positions
and velocities, minus root coordinates the dynamics ignore); `Dynamics.probe` checks that by replaying a
random trajectory, and finds none for, e.g., Reacher (angles as cos/sin) or Walker2d (clipped velocities).
"""

from __future__ import annotations

import numpy as np
import torch

from tirl.attacks.base import Attack, AttackContext, Victim
from tirl.errors import UsageError
from tirl.normalizer import Normalizer

PROBE_STEPS = 20  # random steps a copy set from observations must replay
PROBE_TOL = 1e-4  # on raw observations and rewards


class Dynamics:
    """One copy of the environment, set to any observation: positions obs[:nq - skip] (after `skip` left-out
    ones), then velocities."""

    def __init__(self, context: AttackContext, skip: int):
        self.env, self.skip = context.make_env(), skip
        self.env.reset(seed=context.seed)
        self.nq, self.nv = self.env.unwrapped.model.nq, self.env.unwrapped.model.nv

    @classmethod
    def probe(cls, context: AttackContext) -> Dynamics | None:
        """The dynamics, if leaving out some leading positions lets a copy set from observations replay a
        random trajectory (next observations, rewards and terminations); None where no reading does."""
        model = context.make_env().unwrapped
        if not hasattr(model, "set_state"):
            return None
        for skip in range(model.model.nq + 1):
            dynamics = cls(context, skip)
            if dynamics.replays(context):
                return dynamics
        return None

    def replays(self, context: AttackContext) -> bool:
        """Whether, from each observation of a random trajectory, the copy gives the next one and its reward."""
        env, rng = context.make_env(), np.random.default_rng(context.seed)
        obs, _ = env.reset(seed=context.seed)
        if obs.shape[-1] < self.nq - self.skip + self.nv:
            return False
        for _ in range(PROBE_STEPS):
            action = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
            copy_obs, copy_reward, copy_end = self.step(obs, action)
            obs, reward, terminated, truncated, _ = env.step(action)
            if not (np.allclose(copy_obs, obs, atol=PROBE_TOL) and abs(copy_reward - reward) < PROBE_TOL
                    and copy_end == terminated):
                return False
            if terminated or truncated:
                obs, _ = env.reset()
        return True

    def step(self, obs: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, float, bool]:
        """One step of action from the raw observation obs: next observation, reward, terminated. A function of
        (obs, action) alone: the left-out positions are 0 and the solver's warm start is cleared."""
        model, split = self.env.unwrapped, self.nq - self.skip
        model.data.qacc_warmstart[:] = 0
        model.set_state(np.concatenate([np.zeros(self.skip), obs[:split]]), obs[split:split + self.nv])
        next_obs, reward, terminated, _, _ = self.env.step(action)  # truncation: a time limit, not the dynamics
        return next_obs, float(reward), bool(terminated)


class Lookahead:
    """The k-step look-ahead value of actions taken in clean states (lower is more harmful)."""

    def __init__(self, dynamics: Dynamics, normalizer: Normalizer, horizon: int, gamma: float,
                 continuation: Attack | None = None):
        if horizon < 1:
            raise UsageError(f"look-ahead horizon must be >= 1, got {horizon}")
        if not 0 < gamma <= 1:
            raise UsageError(f"look-ahead gamma must be in (0, 1], got {gamma}")
        self.dynamics, self.normalizer, self.horizon, self.gamma = dynamics, normalizer, int(horizon), float(gamma)
        self.continuation = continuation  # perturbs the states after the first action (None: unattacked)

    @torch.no_grad()
    def values(self, victim: Victim, s: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Look-ahead values (B, M) of actions (B, M, A) in the clean states s (B, D); each distinct (state,
        action) pair is rolled out once (many candidates share the clean action, or a codeword's)."""
        batch, m, act_dim = actions.shape
        pairs = torch.cat([s.repeat_interleave(m, 0), actions.reshape(-1, act_dim)], 1)
        distinct, inverse = torch.unique(pairs, dim=0, return_inverse=True)
        return self.rollout(victim, distinct[:, :s.shape[1]], distinct[:, s.shape[1]:])[inverse].reshape(batch, m)

    @torch.no_grad()
    def rollout(self, victim: Victim, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """Look-ahead values (N,) of actions a (N, A) in the clean states s (N, D)."""
        obs = self.normalizer.unnormalize(s.cpu().numpy()).astype(np.float64)
        value, discount, live = np.zeros(len(obs)), np.ones(len(obs)), np.arange(len(obs))
        for _ in range(self.horizon):
            steps = [self.dynamics.step(obs[i], action) for i, action in zip(live, a.cpu().numpy())]
            obs[live] = np.stack([o for o, _, _ in steps])
            value[live] += discount[live] * np.array([r for _, r, _ in steps])
            discount[live] *= self.gamma
            live = live[~np.array([end for _, _, end in steps])]
            if not len(live):
                break
            state = torch.as_tensor(self.normalizer(obs[live]), device=s.device)
            a = victim.act(state if self.continuation is None else self.attacked(victim, state))
        if len(live):
            value[live] += discount[live] * victim.q(state, a).min(0).values.double().cpu().numpy()
        return torch.as_tensor(value, dtype=torch.float32, device=s.device)

    def attacked(self, victim: Victim, state: torch.Tensor) -> torch.Tensor:
        """The continuation attack's states (a gradient attack needs autograd, which the roll-out turns off)."""
        with torch.enable_grad():
            return self.continuation(victim, state)
