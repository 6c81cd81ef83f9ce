"""Stable-Baselines3 on ECMSim-v0: with ``depth="uint8"`` both images pass SB3's ``check_env`` with
no warning and go through its CNN (NatureCNN), where float32 millimetres would be flattened into
an MLP; one PPO update runs."""

import warnings

import gymnasium as gym
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import NatureCNN

import ecmsim_agents  # noqa: F401  (registers ECMSim-v0)


def test_float32_depth_is_what_sb3_warns_about(server):
    env = gym.make("ECMSim-v0", endpoint=server.endpoint, width=64, height=48)
    with pytest.warns(UserWarning, match="observation depth is an image but its `dtype` is"):
        check_env(env.unwrapped)
    assert not is_image_space(env.observation_space["depth"])
    env.close()


def test_uint8_depth_trains_sb3s_cnn_policy(server):
    # 64 × 48: NatureCNN's smallest input is 36 × 36.
    env = gym.make("ECMSim-v0", endpoint=server.endpoint, width=64, height=48, depth="uint8", max_steps=8)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    for key in ("rgb", "depth"):
        assert is_image_space(env.observation_space[key], check_channels=True), key
    model = PPO("MultiInputPolicy", env, n_steps=64, batch_size=32, n_epochs=1, seed=0, device="cpu")
    extractors = model.policy.features_extractor.extractors
    assert isinstance(extractors["rgb"], NatureCNN) and isinstance(extractors["depth"], NatureCNN)
    model.learn(64)
    assert model.num_timesteps == 64
    env.close()
