#!/usr/bin/env python3
"""Peer trainers on Humanoid-v5, for the side-by-side training throughput in docs/BENCHMARKS.md.

Usage: python benches/peers.py ppo|rppo STEPS

Trains Stable-Baselines3 PPO (MLP) or sb3-contrib RecurrentPPO (LSTM) from initialisation for
STEPS env steps with the settings of the issue: 8 envs, n_steps 256, batch 64, 10 epochs, one
torch thread. Prints one JSON line with the wall time of construction plus learning. Time the
whole command from outside (hyperfine, /usr/bin/time) to compare with `gruppo train`.

Install (a separate venv; none of it is a gruppo dependency):
  python3 -m venv peers && . peers/bin/activate
  pip install torch==2.13.0 stable-baselines3==2.9.2 sb3-contrib==2.9.2 gymnasium==1.4.0 \
      mujoco==3.17.0 imageio packaging
"""
import json
import sys
import time

import torch

torch.set_num_threads(1)

import gymnasium as gym  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.env_util import make_vec_env  # noqa: E402
from stable_baselines3.common.logger import Logger  # noqa: E402
from sb3_contrib import RecurrentPPO  # noqa: E402


def main():
    algo, steps = sys.argv[1], int(sys.argv[2])
    t0 = time.perf_counter()
    env = make_vec_env("Humanoid-v5", n_envs=8, seed=1)
    kwargs = dict(n_steps=256, batch_size=64, n_epochs=10, seed=1, device="cpu", verbose=0)
    if algo == "ppo":
        model = PPO("MlpPolicy", env, **kwargs)
    elif algo == "rppo":
        model = RecurrentPPO("MlpLstmPolicy", env, **kwargs)
    else:
        sys.exit(f"unknown algo {algo!r}: expected ppo or rppo")
    # SB3's default logger writes nothing at verbose=0 but leaves an empty SB3-<date> folder
    # in the temp dir on every run; this one has no outputs and no folder.
    model.set_logger(Logger(folder=None, output_formats=[]))
    model.learn(total_timesteps=steps)
    wall = time.perf_counter() - t0
    print(json.dumps({"algo": algo, "steps": model.num_timesteps, "wall_s": round(wall, 2),
                      "steps_per_s": round(model.num_timesteps / wall, 1),
                      "torch": torch.__version__, "gym": gym.__version__}))


if __name__ == "__main__":
    main()
