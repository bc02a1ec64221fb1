"""Runs a `gruppo export`ed humanoid or walker policy in Gymnasium's own Humanoid-v5 or
Walker2d-v5, with no gruppo code.

POLICY is a TorchScript file (`.pt`, run by torch) or an ONNX file (`.onnx`, run by
onnxruntime); its metadata is POLICY.json.

    python benches/deploy_gymnasium.py POLICY eval [EPISODES]
        EPISODES episodes (default 10), episode k reset by Gymnasium with seed k (its own
        reset noise, as gruppo's: 0.01 for the humanoid, 0.005 for the walker); prints one
        JSON line with the returns.
    python benches/deploy_gymnasium.py POLICY exact ROLLOUT.json
        reset_noise_scale=0, and the policy's actions compared step by step with those of
        `gruppo rollout --run RUN --no-reset-noise -o ROLLOUT.json` (the same start state);
        prints the first step where they differ at all and by more than 1e-6, if any, and the
        largest difference.

Setup (the PyPI wheels of the versions gruppo links): python3 -m venv v &&
v/bin/pip install torch==2.13.0 gymnasium==1.4.0 mujoco==3.17.0 (torch's CPU wheel is
enough: --index-url https://download.pytorch.org/whl/cpu where that index is reachable), and
for ONNX files onnxruntime==1.32.0.
"""
import json
import sys

import gymnasium as gym
import numpy as np
import torch

torch.set_num_threads(1)
path, mode = sys.argv[1], sys.argv[2]
meta = json.load(open(path + ".json"))
GYMNASIUM = {"humanoid": "Humanoid-v5", "walker": "Walker2d-v5"}
assert meta["task"] in GYMNASIUM, f"{path}: a {meta['task']} policy, not humanoid or walker"
env_id = GYMNASIUM[meta["task"]]
low, high = np.array(meta["action_ranges"]).T
act_dim, state_size = meta["act_dim"], meta["state_size"]
if path.endswith(".onnx"):
    import onnxruntime

    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = 1
    session = onnxruntime.InferenceSession(path, options, providers=["CPUExecutionProvider"])

    def act(x, state):
        action, state = session.run(None, {"obs": x, "state": state})
        return action[0], state

    initial_state = np.zeros((1, state_size), np.float32)
else:
    module = torch.jit.load(path)

    def act(x, state):
        with torch.no_grad():
            out = module(torch.from_numpy(x), state)
        return out[0, :act_dim].numpy(), out[:, act_dim:]

    initial_state = torch.zeros(1, state_size)


def episode(env, seed, limit=None):
    """Runs one episode; returns (return, length, actions)."""
    obs, _ = env.reset(seed=seed)
    state = initial_state
    ret, actions = 0.0, []
    while True:
        # gruppo's observations are f32; the policy takes them so.
        action, state = act(np.float32(obs)[None, :], state)
        actions.append(action)
        obs, reward, terminated, truncated, _ = env.step(action)
        ret += reward
        if terminated or truncated or (limit and len(actions) == limit):
            return ret, len(actions), actions


if mode == "eval":
    n = int(sys.argv[3]) if len(sys.argv) > 3 else 10
    env = gym.make(env_id)
    runs = [episode(env, k) for k in range(n)]
    returns = [r for r, _, _ in runs]
    print(json.dumps({
        "env": f"gymnasium 1.4.0 {env_id}", "episodes": n,
        "mean_return": float(np.mean(returns)), "std_return": float(np.std(returns)),
        "mean_length": float(np.mean([l for _, l, _ in runs])), "returns": returns,
    }))
elif mode == "exact":
    steps = json.load(open(sys.argv[3]))["steps"]
    env = gym.make(env_id, reset_noise_scale=0.0)
    _, length, actions = episode(env, 0, limit=len(steps))
    first, first_big, worst = None, None, 0.0
    for t, (mine, theirs) in enumerate(zip(actions, steps)):
        # gruppo's env takes the f32 mean and clamps it to its range in f64, as the export does.
        ref = np.clip(np.float64(np.float32(theirs["action"])), low, high)
        diff = float(np.max(np.abs(mine - ref)))
        worst = max(worst, diff)
        if diff > 0 and first is None:
            first = t
        if diff > 1e-6 and first_big is None:
            first_big = t
    print(json.dumps({"steps_compared": min(length, len(steps)), "first_differing_step": first,
                      "first_step_differing_by_over_1e-6": first_big,
                      "max_abs_action_difference": worst, "episode_length": length}))
else:
    sys.exit(f"unknown mode {mode!r}: eval or exact")
