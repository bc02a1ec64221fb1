"""Runs a `gruppo export`ed humanoid policy in Gymnasium's own Humanoid-v5, with no gruppo code.

    python benches/deploy_gymnasium.py POLICY.pt eval [EPISODES]
        EPISODES episodes (default 10), episode k reset by Gymnasium with seed k (its own
        reset noise, 0.01 as gruppo's); prints one JSON line with the returns.
    python benches/deploy_gymnasium.py POLICY.pt exact ROLLOUT.json
        reset_noise_scale=0, and the policy's actions compared step by step with those of
        `gruppo rollout --run RUN --no-reset-noise -o ROLLOUT.json` (the same start state);
        prints the first step where they differ, if any, and the largest difference.

Setup (the PyPI wheels of the versions gruppo links): python3 -m venv v &&
v/bin/pip install torch==2.13.0 gymnasium==1.4.0 mujoco==3.17.0 (torch's CPU wheel is
enough: --index-url https://download.pytorch.org/whl/cpu where that index is reachable).
"""
import json
import sys

import gymnasium as gym
import numpy as np
import torch

torch.set_num_threads(1)
path, mode = sys.argv[1], sys.argv[2]
meta = json.load(open(path.rsplit(".", 1)[0] + ".json"))
assert meta["task"] == "humanoid", f"{path}: a {meta['task']} policy, not humanoid"
policy = torch.jit.load(path)
act_dim, state_size = meta["act_dim"], meta["state_size"]


def episode(env, seed, limit=None):
    """Runs one episode; returns (return, length, actions)."""
    obs, _ = env.reset(seed=seed)
    state = torch.zeros(1, state_size)
    ret, actions = 0.0, []
    while True:
        # gruppo's observations are f32; the module takes them so.
        x = torch.from_numpy(np.float32(obs)).unsqueeze(0)
        with torch.no_grad():
            out = policy(x, state)
        action, state = out[0, :act_dim].numpy(), out[:, act_dim:]
        actions.append(action)
        obs, reward, terminated, truncated, _ = env.step(action)
        ret += reward
        if terminated or truncated or (limit and len(actions) == limit):
            return ret, len(actions), actions


if mode == "eval":
    n = int(sys.argv[3]) if len(sys.argv) > 3 else 10
    env = gym.make("Humanoid-v5")
    runs = [episode(env, k) for k in range(n)]
    returns = [r for r, _, _ in runs]
    print(json.dumps({
        "env": "gymnasium 1.4.0 Humanoid-v5", "episodes": n,
        "mean_return": float(np.mean(returns)), "std_return": float(np.std(returns)),
        "mean_length": float(np.mean([l for _, l, _ in runs])), "returns": returns,
    }))
elif mode == "exact":
    steps = json.load(open(sys.argv[3]))["steps"]
    env = gym.make("Humanoid-v5", reset_noise_scale=0.0)
    _, length, actions = episode(env, 0, limit=len(steps))
    first, worst = None, 0.0
    for t, (mine, theirs) in enumerate(zip(actions, steps)):
        # gruppo's env takes the f32 mean and clamps it to ±0.4 in f64, as the module does.
        ref = np.clip(np.float64(np.float32(theirs["action"])), -0.4, 0.4)
        diff = float(np.max(np.abs(mine - ref)))
        worst = max(worst, diff)
        if diff > 0 and first is None:
            first = t
    print(json.dumps({"steps_compared": min(length, len(steps)), "first_differing_step": first,
                      "max_abs_action_difference": worst}))
else:
    sys.exit(f"unknown mode {mode!r}: eval or exact")
