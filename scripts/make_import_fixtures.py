"""Checkpoints of the two most used Atari DQN codebases, saved the way each saves them, for
`tests/import_victims.rs` (issue 14). Needs the full PyTorch wheel (SEQATTACK_TORCH=full) and
stable-baselines3 (scripts/requirements-import.txt).

    python scripts/make_import_fixtures.py OUT_DIR

writes into OUT_DIR:
- cleanrl.cleanrl_model: CleanRL dqn_atari.py's QNetwork (randomly initialised, 6 actions),
  `torch.save(q_network.state_dict(), path)` as CleanRL's --save-model does;
- sb3.zip: a Stable-Baselines3 DQN("CnnPolicy") on a 4x84x84 uint8 Box, `model.save(path)`;
- reference.npz: 5 observations (uint8 [5,4,84,84], channels = frame stack, oldest first) and
  each network's Q-values on them as PyTorch computes them (float32 [5,6]);
- evil.pt: a torch.save'd dict whose second entry unpickles to os.system("touch <marker>"),
  which a safe loader must refuse without running it;
- mismatched architectures, CleanRL-named, all zeros (tiny in git): 8-actions (another
  action set), dueling (an extra value head), small-torso (16 first-layer filters).

Weights are the libraries' own random initialisations, then rounded per tensor to a few levels of
their largest magnitude so the fixtures compress in git; they are still arbitrary f32 values
to the importer.
"""

import os
import sys

import numpy as np
import torch
import torch.nn as nn


class QNetwork(nn.Module):
    """CleanRL dqn_atari.py's network (same module names, same forward)."""

    def __init__(self, n_actions):
        super().__init__()
        self.network = nn.Sequential(
            nn.Conv2d(4, 32, 8, stride=4),
            nn.ReLU(),
            nn.Conv2d(32, 64, 4, stride=2),
            nn.ReLU(),
            nn.Conv2d(64, 64, 3, stride=1),
            nn.ReLU(),
            nn.Flatten(),
            nn.Linear(3136, 512),
            nn.ReLU(),
            nn.Linear(512, n_actions),
        )

    def forward(self, x):
        return self.network(x / 255.0)


def quantise(module):
    with torch.no_grad():
        for p in module.parameters():
            s = p.abs().max().clamp_min(1e-12)
            p.copy_(torch.round(p / s * 3) / 3 * s)


class Evil:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def observations():
    rng = np.random.default_rng(14)
    obs = rng.integers(0, 256, size=(5, 4, 84, 84), dtype=np.uint8)
    obs[0] = 0
    obs[1] = 255
    return obs


def main(out):
    os.makedirs(out, exist_ok=True)
    torch.manual_seed(14)
    obs = observations()
    x = torch.as_tensor(obs).float()

    q_network = QNetwork(6)
    quantise(q_network)
    torch.save(q_network.state_dict(), os.path.join(out, "cleanrl.cleanrl_model"))
    with torch.no_grad():
        q_cleanrl = q_network(x).numpy()

    import gymnasium as gym
    from stable_baselines3 import DQN

    class Frames(gym.Env):
        observation_space = gym.spaces.Box(0, 255, (4, 84, 84), np.uint8)
        action_space = gym.spaces.Discrete(6)

        def reset(self, seed=None, options=None):
            return np.zeros((4, 84, 84), np.uint8), {}

        def step(self, a):
            return np.zeros((4, 84, 84), np.uint8), 0.0, False, False, {}

    model = DQN("CnnPolicy", Frames(), buffer_size=100, learning_starts=0, seed=14, device="cpu")
    quantise(model.policy)
    model.save(os.path.join(out, "sb3.zip"))
    with torch.no_grad():
        q_sb3 = model.q_net(x).numpy()

    np.savez(
        os.path.join(out, "reference.npz"),
        obs=obs,
        q_cleanrl=q_cleanrl.astype(np.float32),
        q_sb3=q_sb3.astype(np.float32),
    )
    torch.save(
        {"network.0.weight": torch.zeros(1), "payload": Evil("seqattack-pwned")},
        os.path.join(out, "evil.pt"),
    )
    shapes = {k: tuple(v.shape) for k, v in q_network.state_dict().items()}

    def zeros(changes, extra=None):
        sd = {k: torch.zeros(changes.get(k, s)) for k, s in shapes.items()}
        sd.update(extra or {})
        return sd

    torch.save(
        zeros({"network.9.weight": (8, 512), "network.9.bias": (8,)}),
        os.path.join(out, "8-actions.cleanrl_model"),
    )
    torch.save(
        zeros({}, {"value.weight": torch.zeros(1, 512), "value.bias": torch.zeros(1)}),
        os.path.join(out, "dueling.cleanrl_model"),
    )
    torch.save(
        zeros({"network.0.weight": (16, 4, 8, 8), "network.0.bias": (16,)}),
        os.path.join(out, "small-torso.cleanrl_model"),
    )
    print(f"wrote {out}: cleanrl.cleanrl_model, sb3.zip, reference.npz, evil.pt, mismatches")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "tests/fixtures/import")
