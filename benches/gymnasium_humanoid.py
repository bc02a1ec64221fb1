"""Reference trajectories from Gymnasium's Humanoid-v5 and Walker2d-v5 for tests/golden/.

    python benches/gymnasium_humanoid.py [ENV [BOUND]]

Runs ENV (default Humanoid-v5) with reset_noise_scale=0 and 200 seeded uniform actions in
[-BOUND, BOUND] (default 0.4, the humanoid's ctrlrange) until the episode ends, and stores
the actions, observations (rounded to f32, as gruppo's) and rewards. A BOUND beyond the
ctrlrange checks the control cost of actions MuJoCo clamps: Humanoid-v5 prices the clamped
`data.ctrl`, Walker2d-v5 the action as given. Setup: python3 -m venv v && v/bin/pip install
gymnasium==1.4.0 mujoco==3.17.0 imageio packaging; then
    v/bin/python benches/gymnasium_humanoid.py > tests/golden/gymnasium-humanoid-v5.json
    v/bin/python benches/gymnasium_humanoid.py Humanoid-v5 1.0 > tests/golden/gymnasium-humanoid-v5-wide.json
    v/bin/python benches/gymnasium_humanoid.py Walker2d-v5 0.9 > tests/golden/gymnasium-walker2d-v5.json
    v/bin/python benches/gymnasium_humanoid.py Walker2d-v5 2.0 > tests/golden/gymnasium-walker2d-v5-wide.json
"""
import json
import sys

import gymnasium as gym
import numpy as np

name = sys.argv[1] if len(sys.argv) > 1 else "Humanoid-v5"
bound = float(sys.argv[2]) if len(sys.argv) > 2 else 0.4
env = gym.make(name, reset_noise_scale=0.0)
act_dim = env.action_space.shape[0]
actions = np.random.default_rng(0).uniform(-bound, bound, size=(200, act_dim)).astype(np.float32)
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
source = f"gymnasium 1.4.0 {name}, mujoco 3.17.0, reset_noise_scale=0"
if bound != 0.4:
    source += f", actions U(-{bound}, {bound})"
print(json.dumps({"source": source, "steps": steps}))
