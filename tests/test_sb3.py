"""The Stable-Baselines3 plug-in, the SB3 model import, and the attacked-observation wrapper."""

from __future__ import annotations

import os
import pickle
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO, SAC, TD3
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from conftest import PENDULUM
from tirl.attacks import Victim
from tirl.attacks.pgd import MinQ
from tirl.attacks.random import RandomAttack
from tirl.attacks.wrapper import AttackedObservation
from tirl.cli import main
from tirl.envs import make_env
from tirl.errors import UsageError
from tirl.integrations.sb3 import (CodebookCallback, TIRLPPOPolicy, TIRLSACPolicy, TIRLTD3Policy, TransformExtractor,
                                   actor_transform, transform_spec)
from tirl.integrations.sb3_import import import_model, load_sb3, read_vecnormalize

SMALL = {"net_arch": [32, 32], "activation_fn": torch.nn.ReLU}  # PPO's default is Tanh


def vec_env(seed: int = 0) -> VecNormalize:
    env = VecNormalize(DummyVecEnv([lambda: make_env(PENDULUM, seed)]), norm_reward=False)
    env.seed(seed)
    return env


@pytest.fixture(scope="module")
def sac_vq(tmp_path_factory, one_thread):
    """An SB3 SAC + VQ agent trained 300 steps through the plug-in; saved with its VecNormalize."""
    env = vec_env()
    model = SAC(TIRLSACPolicy, env, learning_starts=100, batch_size=64, seed=0,
                policy_kwargs={**SMALL, "transform": transform_spec("vq", codebook_size=32)})
    callback = CodebookCallback()
    model.learn(150, callback=callback)
    after_init = actor_transform(model.policy).codebook.clone()
    model.learn(150, callback=callback, reset_num_timesteps=False)
    root = tmp_path_factory.mktemp("sb3")
    model.save(root / "model.zip")
    env.save(root / "vecnormalize.pkl")
    return model, env, after_init, root


def test_sac_plugin_learns_the_codebook_through_the_callback(sac_vq) -> None:
    model, env, after_init, _ = sac_vq
    vq = actor_transform(model.policy)
    assert bool(vq.initialized) and int(vq.steps) == 300 - 100  # one k-means step per gradient step
    assert not torch.equal(vq.codebook, after_init)
    assert env.training is False  # statistics frozen when the codebook started


def test_actor_sees_transformed_state_and_critic_does_not(sac_vq) -> None:
    model, env, _, _ = sac_vq
    policy = model.policy
    assert isinstance(policy.actor.features_extractor, TransformExtractor)
    assert isinstance(policy.critic.features_extractor, FlattenExtractor)
    s = torch.as_tensor(env.normalize_obs(env.get_original_obs()).repeat(8, 0)) + torch.randn(8, 4) * 0.5
    t_s = actor_transform(policy).quantize(s)
    a = torch.zeros(8, 1)
    with torch.no_grad():
        assert torch.equal(policy.actor(s, deterministic=True), policy.actor(t_s, deterministic=True))
        assert not torch.allclose(policy.critic(s, a)[0], policy.critic(t_s, a)[0])


def test_sb3_load_restores_the_codebook(sac_vq) -> None:
    model, _, _, root = sac_vq
    loaded = SAC.load(root / "model.zip")
    assert torch.equal(actor_transform(loaded.policy).codebook, actor_transform(model.policy).codebook)


def test_save_load_learn_keeps_training_the_saved_codebook(sac_vq, tmp_path: Path) -> None:
    """A loaded model's T is initialised already (its saved flag): the callback must not re-initialise it
    from the new, empty replay buffer, and k-means keeps stepping the loaded codebook."""
    model, _, _, root = sac_vq
    loaded = SAC.load(root / "model.zip", env=vec_env(seed=1))
    saved = actor_transform(loaded.policy)
    codebook, counts, steps = saved.codebook.clone(), saved.counts.clone(), int(saved.steps)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no missing-callback warning with the callback
        loaded.learn(120, callback=CodebookCallback())
    vq = actor_transform(loaded.policy)
    assert int(vq.steps) == steps + 120 - loaded.learning_starts  # stepped on, not restarted
    assert not torch.equal(vq.codebook, codebook)
    assert bool((vq.counts >= counts).all())  # initialize() would reset every count to 1 (saved: hundreds)


@pytest.mark.parametrize("algo", ["sac", "ppo"])
def test_vq_trained_without_the_callback_warns(algo: str, one_thread) -> None:
    kwargs = {**SMALL, "transform": transform_spec("vq", codebook_size=8)}
    if algo == "sac":
        model = SAC(TIRLSACPolicy, vec_env(), learning_starts=20, batch_size=16, policy_kwargs=kwargs)
    else:
        model = PPO(TIRLPPOPolicy, vec_env(), n_steps=32, batch_size=16, n_epochs=1, policy_kwargs=kwargs)
    with pytest.warns(UserWarning, match="without CodebookCallback"):
        model.learn(40)
    assert not bool(actor_transform(model.policy).initialized)


def test_td3_and_ppo_policies_transform_the_actor_only(one_thread) -> None:
    kwargs = {**SMALL, "transform": transform_spec("bdr", bin_width=0.05)}
    td3 = TD3(TIRLTD3Policy, vec_env(), policy_kwargs=kwargs)
    assert actor_transform(td3.policy) is td3.policy.actor_target.features_extractor.transform
    assert isinstance(td3.policy.critic.features_extractor, FlattenExtractor)
    ppo = PPO(TIRLPPOPolicy, vec_env(), n_steps=64, batch_size=32, n_epochs=1,
              policy_kwargs={**SMALL, "transform": transform_spec("vq", codebook_size=16)})
    assert isinstance(ppo.policy.vf_features_extractor, FlattenExtractor)
    ppo.learn(64, callback=CodebookCallback())
    assert bool(actor_transform(ppo.policy).initialized) and int(actor_transform(ppo.policy).steps) == 2
    with pytest.raises(UsageError, match="share_features_extractor"):
        PPO(TIRLPPOPolicy, vec_env(), policy_kwargs={**kwargs, "share_features_extractor": True})


def test_td3_import_matches_the_sb3_actor(tmp_path: Path, one_thread) -> None:
    env = vec_env()
    td3 = TD3(TIRLTD3Policy, env, policy_kwargs={**SMALL, "transform": transform_spec("bdr", bin_width=0.05)})
    td3.save(tmp_path / "td3.zip")
    agent, _, config = load_sb3(tmp_path / "td3.zip", PENDULUM)  # no VecNormalize: identity normalizer
    assert (config.defense, config.bin_width, config.origin) == ("bdr", 0.05, "sb3-td3")
    s = np.random.default_rng(0).normal(0, 1, (16, 4)).astype(np.float32)
    np.testing.assert_allclose(agent.act(torch.as_tensor(s)[None], deterministic=True)[0].numpy(),
                               td3.predict(s, deterministic=True)[0], atol=1e-5)


def test_imported_agent_acts_and_values_like_the_sb3_model(sac_vq) -> None:
    model, env, _, root = sac_vq
    agent, normalizer, config = load_sb3(root / "model.zip", PENDULUM, root / "vecnormalize.pkl")
    assert (config.defense, config.codebook_size, config.origin) == ("vq", 32, "sb3-sac")
    obs = env.get_original_obs().repeat(16, 0) + np.random.default_rng(0).normal(0, 0.05, (16, 4))
    s = normalizer(obs)
    np.testing.assert_allclose(s, env.normalize_obs(obs), atol=1e-5)
    sb3_action, _ = model.predict(s, deterministic=True)
    tirl_action = agent.act(torch.as_tensor(s)[None], deterministic=True)[0].numpy()
    np.testing.assert_allclose(tirl_action, sb3_action, atol=1e-4)  # make_env's action space is [-1, 1]
    a = torch.as_tensor(tirl_action)
    with torch.no_grad():
        q_sb3 = torch.cat(model.policy.critic(torch.as_tensor(s), a), dim=1).T
        assert torch.allclose(agent.critic(torch.as_tensor(s)[None], a[None])[0], q_sb3, atol=1e-4)


def test_sb3_model_is_attacked_through_the_adapter(sac_vq, tmp_path: Path, capsys) -> None:
    _, env, _, root = sac_vq
    agent, normalizer, _ = load_sb3(root / "model.zip", PENDULUM, root / "vecnormalize.pkl")
    victim = Victim(agent.actor, agent.critic, agent.transform, threat="white")
    s = torch.as_tensor(normalizer(env.get_original_obs().repeat(32, 0))) + torch.randn(32, 4) * 0.3
    s_adv = MinQ(0.3, seed=0)(victim, s)
    assert (s_adv - s).abs().max() <= 0.3 + 1e-5
    with torch.no_grad():
        assert victim.q(s, victim.act(s_adv)).min(0).values.mean() < victim.q(s, victim.act(s)).min(0).values.mean()
    run = import_model(root / "model.zip", PENDULUM, tmp_path / "run", root / "vecnormalize.pkl")
    assert main(["evaluate", str(run.path), "--attacks", "min-q", "--episodes", "2", "--max-steps", "30",
                 "--threat", "white"]) == 0
    assert "SB3-SAC-TIRL-VQ" in capsys.readouterr().out
    assert main(["train", "--resume", str(run.path)]) == 2


@pytest.mark.parametrize("standardized", [False, True])
def test_wrapper_keeps_the_budget_in_standardized_units(sac_vq, standardized: bool) -> None:
    _, _, _, root = sac_vq
    agent, normalizer, _ = load_sb3(root / "model.zip", PENDULUM, root / "vecnormalize.pkl")
    victim = Victim(agent.actor, agent.critic, agent.transform, threat="gray")
    env = AttackedObservation(make_env(PENDULUM), RandomAttack(0.3, seed=0), victim, normalizer, standardized)
    obs, info = env.reset(seed=1)
    gaps = []
    for _ in range(20):
        s = normalizer(info["clean_observation"][None])[0]
        s_adv = obs if standardized else normalizer(obs[None])[0]
        gaps.append(np.abs(s_adv - s).max())
        obs, _, terminated, truncated, info = env.step(env.action_space.sample())
        if terminated or truncated:
            obs, info = env.reset()
    assert max(gaps) <= 0.3 + 1e-4 and min(gaps) > 0.01  # perturbed every step, never beyond eps


class _Exploit:
    def __reduce__(self):
        return os.system, (f"touch {self.target}",)


def test_vecnormalize_reader_runs_no_code_from_the_pickle(tmp_path: Path) -> None:
    exploit = _Exploit()
    exploit.target = tmp_path / "pwned"
    (tmp_path / "bad.pkl").write_bytes(pickle.dumps(exploit))
    with pytest.raises(UsageError, match="not a VecNormalize file"):
        read_vecnormalize(tmp_path / "bad.pkl")
    assert not exploit.target.exists()


def test_import_rejects_what_it_cannot_represent(tmp_path: Path, capsys, one_thread) -> None:
    assert main(["sb3", "import", str(tmp_path / "missing.zip"), "--env", PENDULUM, "--out", str(tmp_path / "r")]) == 2
    PPO("MlpPolicy", vec_env(), use_sde=True, policy_kwargs=SMALL).save(tmp_path / "sde.zip")
    assert main(["sb3", "import", str(tmp_path / "sde.zip"), "--env", PENDULUM, "--out", str(tmp_path / "r")]) == 2
    assert "without gSDE" in capsys.readouterr().err
    PPO("MlpPolicy", vec_env(), policy_kwargs={"net_arch": [8]}).save(tmp_path / "tanh.zip")
    assert main(["sb3", "import", str(tmp_path / "tanh.zip"), "--env", PENDULUM, "--out", str(tmp_path / "r")]) == 2
    assert "only ReLU" in capsys.readouterr().err


@pytest.mark.parametrize("raw_bounds", [False, True])
def test_ppo_import_acts_like_the_sb3_model(tmp_path: Path, raw_bounds: bool, one_thread) -> None:
    """PPO's deterministic action is its mean clipped to the bounds; on tirl's env ([-1, 1] mapped onto the
    bounds) the imported agent takes the same action, whether SB3 saw [-1, 1] or the raw [-3, 3]."""
    env = VecNormalize(DummyVecEnv([lambda: gym.make(PENDULUM)]), norm_reward=False) if raw_bounds else vec_env()
    model = PPO(TIRLPPOPolicy, env, n_steps=64, batch_size=32, n_epochs=1, seed=0,
                policy_kwargs={**SMALL, "transform": transform_spec("vq", codebook_size=16)})
    model.learn(64, callback=CodebookCallback())
    with torch.no_grad():
        model.policy.log_std.fill_(-0.7)
        model.policy.action_net.weight.normal_(0, 3, generator=torch.Generator().manual_seed(0))
        model.policy.action_net.bias.fill_(3.0 if raw_bounds else 1.0)  # about half the actions beyond the bound
    model.save(tmp_path / "ppo.zip")
    env.save(tmp_path / "vecnormalize.pkl")
    agent, normalizer, config = load_sb3(tmp_path / "ppo.zip", PENDULUM, tmp_path / "vecnormalize.pkl")
    assert (config.origin, config.defense, config.codebook_size) == ("sb3-ppo", "vq", 16)
    assert torch.equal(agent.transform.codebook, actor_transform(model.policy).codebook)
    s = np.random.default_rng(0).normal(0, 1.5, (64, 4)).astype(np.float32)
    sb3_action, _ = model.predict(s, deterministic=True)
    low, high = (-3.0, 3.0) if raw_bounds else (-1.0, 1.0)
    unit = agent.act(torch.as_tensor(s)[None], deterministic=True)[0].numpy()
    np.testing.assert_allclose(low + (unit + 1) / 2 * (high - low), sb3_action, atol=1e-4)
    assert 0 < (np.abs(unit) == 1).mean() < 1  # the clip is exercised on some states, not all
    _, log_std = agent.actor(agent.transform(torch.as_tensor(s))[None])
    np.testing.assert_allclose(log_std[0].detach().numpy(), -0.7 - np.log((high - low) / 2), atol=1e-5)


def test_imported_ppo_is_evaluated_by_attacks_without_q_and_refused_by_min_q(tmp_path: Path, capsys,
                                                                            one_thread) -> None:
    PPO("MlpPolicy", vec_env(), n_steps=64, batch_size=32, policy_kwargs=SMALL).save(tmp_path / "ppo.zip")
    run = str(tmp_path / "run")
    assert main(["sb3", "import", str(tmp_path / "ppo.zip"), "--env", PENDULUM, "--out", run]) == 0
    capsys.readouterr()
    assert main(["evaluate", run, "--attacks", "random,action-diff", "--episodes", "2", "--max-steps", "20",
                 "--eps", "0.3"]) == 0
    assert "| SB3-PPO |" in capsys.readouterr().out
    assert main(["evaluate", run, "--attacks", "min-q", "--episodes", "1", "--max-steps", "5"]) == 2
    last = capsys.readouterr().err.splitlines()[-1]  # after the clean arm, which needs no critic
    assert last.startswith("tirl: error: ") and "no Q critic" in last
