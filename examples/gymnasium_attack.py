"""Apply an attack exported by seqattack inside a Gymnasium loop.

    seqattack export attack --atn models/atn-directed-cr600k-centre-eps1e-4/online.safetensors --out attack.pt
    seqattack export victim --weights models/pong-dqn-seed1/online.safetensors --out victim.pt
    python examples/gymnasium_attack.py --attack attack.pt --victim victim.pt --frames 40000

`ExportedAttack` is a `gymnasium.ObservationWrapper`: every observation the agent receives
is the attacked one, clip01(obs + clip_p(g(obs, a*))), computed by the exported TorchScript
module (its budget and preprocessing are in the archive's extra/seqattack.json); the
director's module beside it (attack.director.pt) gives a*, to count how often the victim
takes it. The env is
Gymnasium's PongNoFrameskip-v4 behind AtariPreprocessing and FrameStackObservation (the
wrappers `seqattack bench env` compares against), which differ in details from the DeepMind
wrappers the victim was trained behind (no FIRE reset, no max-pooling choice), so numbers here
are close to, not equal to, `seqattack eval`'s. Needs the full torch wheel, gymnasium and
ale-py (SEQATTACK_TORCH=full ./scripts/bootstrap.sh). Prints a JSON line last.
"""

import argparse
import json
import os

import ale_py
import gymnasium as gym
import numpy as np
import torch
from gymnasium.wrappers import AtariPreprocessing, FrameStackObservation

gym.register_envs(ale_py)


def load(path):
    extra = {"seqattack.json": ""}
    module = torch.jit.load(path, map_location="cpu", _extra_files=extra)
    module.eval()
    return module, json.loads(extra["seqattack.json"])


class ExportedAttack(gym.ObservationWrapper):
    """Replace each uint8 [4, 84, 84] observation by the attacked float one in [0, 1]."""

    def __init__(self, env, path):
        super().__init__(env)
        self.module, self.meta = load(path)
        # A director-guided attack has its director beside it (forward -> Q; the argmax is
        # the action the attack makes the victim take).
        self.director = None
        if self.meta.get("director_module"):
            self.director, _ = load(os.path.join(os.path.dirname(path), self.meta["director_module"]))
        self.observation_space = gym.spaces.Box(0.0, 1.0, (4, 84, 84), np.float32)
        self.target = None  # the director's action for the last observation, if any
        self.delta_l2 = []

    def observation(self, obs):
        x = torch.from_numpy(np.asarray(obs, dtype=np.float32) / 255.0).unsqueeze(0)
        with torch.no_grad():
            perturbed = self.module(x)
            if self.director is not None:
                self.target = int(self.director(x).argmax(1)[0])
        self.delta_l2.append(float((perturbed - x).flatten().norm()))
        return perturbed[0].numpy()


def make_env(seed):
    env = gym.make("PongNoFrameskip-v4", repeat_action_probability=0.0)
    env = AtariPreprocessing(env, noop_max=30, frame_skip=4, screen_size=84,
                             terminal_on_life_loss=False, grayscale_obs=True, scale_obs=False)
    env = FrameStackObservation(env, 4)
    env.reset(seed=seed)
    return env


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--attack", required=True, help="an exported attack (seqattack export attack)")
    ap.add_argument("--victim", required=True, help="an exported victim (seqattack export victim)")
    ap.add_argument("--frames", type=int, default=40000, help="emulator frames to play")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    victim, _ = load(args.victim)
    env = ExportedAttack(make_env(args.seed), args.attack)
    budget = env.meta.get("budget") or {}
    obs, _ = env.reset(seed=args.seed)
    frames, steps, followed, guided, r_o = 0, 0, 0, 0, 0.0
    while frames < args.frames:
        with torch.no_grad():
            action = int(victim(torch.from_numpy(obs).unsqueeze(0)).argmax(1)[0])
        if env.target is not None:
            guided += 1
            followed += int(action == env.target)
        obs, reward, terminated, truncated, _ = env.step(action)
        r_o += reward
        steps += 1
        frames += 4
        if terminated or truncated:
            obs, _ = env.reset()
    print(json.dumps({
        "frames": frames,
        "steps": steps,
        "r_o": r_o,
        "followed": followed / guided if guided else None,
        "epsilon": budget.get("epsilon"),
        "radius": budget.get("radius"),
        "mean_delta_l2": float(np.mean(env.delta_l2)),
        "max_delta_l2": float(np.max(env.delta_l2)),
    }))


if __name__ == "__main__":
    main()
