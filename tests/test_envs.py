"""Gymnasium environments: the checker, spaces, determinism, the vectorised version over the batched simulator."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import fly360.envs  # noqa: F401  (registers the ids)
from fly360.envs import IDS, Fly360VectorEnv


@pytest.mark.parametrize("env_id", list(IDS))
def test_gymnasium_env_checker_passes(env_id):
    env = gym.make(env_id, duration=1.0)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=1)
    assert obs["depth"].shape == (1, 64, 128) and obs["state"].shape == (10,)
    assert env.observation_space.contains(obs)


def test_episode_truncates_at_its_duration_and_never_terminates_on_collision():
    env = gym.make("Fly360Hover-v0", duration=1.0).unwrapped
    env.reset(seed=0)
    flags = [env.step(np.zeros(3, np.float32))[2:4] for _ in range(15)]
    assert [t for t, _ in flags] == [False] * 15
    assert [tr for _, tr in flags] == [False] * 14 + [True]


def test_same_seed_same_observations_and_rewards():
    def rollout(seed):
        env = gym.make("Fly360Film-v0", duration=1.0).unwrapped
        obs, _ = env.reset(seed=seed)
        out = [obs["state"]]
        for _ in range(4):
            obs, r, *_ = env.step(np.array([0.5, 0.0, 0.0], np.float32))
            out += [obs["state"], np.array([r])]
        return np.concatenate(out)

    assert np.array_equal(rollout(3), rollout(3))
    assert not np.array_equal(rollout(3), rollout(4))


def test_vector_env_steps_the_batch_and_autoresets():
    venv = gym.make_vec("Fly360Follow-v0", num_envs=3, vectorization_mode="vector_entry_point", duration=0.4)
    assert isinstance(venv.unwrapped, Fly360VectorEnv)
    obs, _ = venv.reset(seed=0)
    assert obs["depth"].shape == (3, 1, 64, 128) and obs["state"].shape == (3, 10)
    for _ in range(6):
        obs, reward, term, trunc, info = venv.step(venv.action_space.sample())
        assert reward.shape == (3,) and np.isfinite(reward).all() and not term.any()
    assert trunc.all()
    obs, reward, term, trunc, _ = venv.step(venv.action_space.sample())  # next-step autoreset
    assert not trunc.any() and (reward == 0).all()
    assert venv.observation_space.contains(obs)


def test_reward_penalises_flying_into_an_obstacle():
    env = gym.make("Fly360Hover-v0", duration=3.0, objects=0).unwrapped
    env.reset(seed=2)
    still = sum(env.step(np.zeros(3, np.float32))[1] for _ in range(20))
    env.reset(seed=2)
    down = sum(env.step(np.array([0.0, 0.0, -3.0], np.float32))[1] for _ in range(20))  # into the ground
    assert down < still


def test_follow_env_takes_the_goal_offset():
    env = gym.make("Fly360Follow-v0", duration=1.0, offset=(3.0, 1.0)).unwrapped
    env.reset(seed=2)
    batch = env.core.batch
    assert batch.spec.offset == (3.0, 1.0)
    h = batch.target_heading(batch.state.t)[0]
    ahead = batch.target(batch.state.t)[0] + torch.tensor(
        [3 * torch.cos(h) - torch.sin(h), 3 * torch.sin(h) + torch.cos(h), 0.0], dtype=torch.float64
    )
    assert torch.allclose(batch.state.p[0].double(), ahead, atol=1e-4)  # it starts at its goal
    venv = gym.make_vec(
        "Fly360Follow-v0", num_envs=2, vectorization_mode="vector_entry_point", duration=0.4, offset=(0.0, 2.0)
    )
    venv.reset(seed=0)
    assert venv.unwrapped.core.batch.spec.offset == (0.0, 2.0)
    with pytest.raises(Exception, match="follow task only"):
        gym.make("Fly360Hover-v0", offset=(1.0, 0.0))
