"""Reference trajectory from Gymnasium's Humanoid-v5 for tests/golden/gymnasium-humanoid-v5.json.

Runs Humanoid-v5 with reset_noise_scale=0 and 200 seeded uniform actions in [-0.4, 0.4] until
the episode ends, and stores the actions, observations (rounded to f32, as gruppo's) and
rewards. Setup: python3 -m venv v && v/bin/pip install gymnasium==1.4.0 mujoco==3.17.0
imageio packaging; then: v/bin/python benches/gymnasium_humanoid.py > tests/golden/gymnasium-humanoid-v5.json
"""
import json

import gymnasium as gym
import numpy as np

env = gym.make("Humanoid-v5", reset_noise_scale=0.0)
actions = np.random.default_rng(0).uniform(-0.4, 0.4, size=(200, 17)).astype(np.float32)
env.reset(seed=0)
steps = []
for a in actions:
    obs, reward, terminated, truncated, _ = env.step(a.astype(np.float64))
    steps.append({
        "action": [float(x) for x in a],
        "obs": [float(x) for x in np.float32(obs)],
        "reward": float(reward),
        "terminated": bool(terminated),
    })
    if terminated or truncated:
        break
print(json.dumps({"source": "gymnasium 1.4.0 Humanoid-v5, mujoco 3.17.0, reset_noise_scale=0", "steps": steps}))
