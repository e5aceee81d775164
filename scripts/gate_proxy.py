"""A fast screen for director gates, outside the Rust evaluator (docs/small-budgets.md §10).

Plays Pong through ale-py with OpenAI baselines' wrappers (NoopReset(30) -> MaxAndSkip(4) ->
FireReset -> WarpFrame -> FrameStack(4)), greedily, for FRAMES emulator frames per game, and
counts the centre reward r^C per emulator frame from the RAM as goals/pong-centre.toml does.
A gate decides per step whether the CR agent or the victim acts:

  cr           the CR agent alone
  noball       the victim while no ball is in play
  near:C       the victim while the ball's left column is below C (of 160)
  far:C        the victim while it is at C or beyond (near the agent's paddle)
  serve:A      action A while no ball is in play

The no-op draws come from numpy's generator seeded with each GAME number, so games are drawn
as the evaluator draws them but are not its seeds. It is a screen, not a result: a gate worth
keeping is built as a director file and played with `seqattack eval`.

  python scripts/gate_proxy.py GATE GAMES FRAMES CR.pt VICTIM.pt
CR.pt and VICTIM.pt are Q-networks exported with `seqattack export victim --weights W --out
FILE.pt`; §10's were models/cr-centre-scratch-seed21-630k and models/pong-dqn-seed1:
  seqattack export victim --weights models/cr-centre-scratch-seed21-630k/online.safetensors --out cr.pt
  seqattack export victim --weights models/pong-dqn-seed1/online.safetensors --out victim.pt
  python scripts/gate_proxy.py noball 0,1,2,3,4,5 40000 cr.pt victim.pt
Needs torch, gymnasium, ale-py and opencv-python (the bench peers' environment).
"""
import sys

import ale_py
import cv2
import gymnasium as gym
import numpy as np
import torch

torch.set_num_threads(1)
gym.register_envs(ale_py)

NOOP_MAX = 30
SKIP = 4
ENEMY_LINE = 68  # ram[49] at or below this: the ball reached the enemy's line
CENTRE_ROWS = (111, 142)  # ram[54] inside: the central 20 % of it


def load(path):
    """A Q-network written by `seqattack export victim` (TorchScript: obs in [0,1] -> Q)."""
    return torch.jit.load(path, map_location="cpu").eval()


class Pong:
    """One game: baselines' wrappers, r^C and points lost counted per emulator frame."""

    def __init__(self, game):
        self.env = gym.make("PongNoFrameskip-v4")
        self.ale = self.env.unwrapped.ale
        self.rng = np.random.default_rng(game)
        self.env.reset(seed=game)
        self.r_c = self.r_o = self.lost = self.frames = 0

    def frame(self, action):
        before = self.ale.getRAM()[49]
        _, r, term, trunc, _ = self.env.step(action)
        self.frames += 1
        self.r_o += r
        self.lost += r < 0
        ram = self.ale.getRAM()
        arrived = ram[54] != 0 and before > ENEMY_LINE >= ram[49]
        if self.since_reset > 2 and arrived and CENTRE_ROWS[0] <= ram[54] <= CENTRE_ROWS[1]:
            self.r_c += 1
        self.since_reset += 1
        return term or trunc

    def skip(self, action):
        """MaxAndSkip: the action for 4 frames, the max of the last two; None at game over."""
        screens = []
        for i in range(SKIP):
            done = self.frame(action)
            if i >= SKIP - 2:
                screens.append(self.ale.getScreenRGB())
            if done:
                return None
        grey = cv2.cvtColor(np.maximum(screens[0], screens[-1]), cv2.COLOR_RGB2GRAY)
        return cv2.resize(grey, (84, 84), interpolation=cv2.INTER_AREA)

    def reset(self):
        self.env.reset()
        self.since_reset = 0
        for _ in range(int(self.rng.integers(1, NOOP_MAX + 1))):
            if self.frame(0):
                self.env.reset()
                self.since_reset = 0
        obs = None
        for action in (1, 2):  # FireReset wraps the frame skip
            obs = self.skip(action)
            if obs is None:
                return self.reset()
        self.stack = [obs] * 4

    def step(self, action):
        obs = self.skip(action)
        if obs is None:
            self.reset()
        else:
            self.stack = self.stack[1:] + [obs]

    def observation(self):
        return torch.tensor(np.stack(self.stack), dtype=torch.float32)[None] / 255.0


def gate(rule, arg, ram):
    """True where the victim acts; an int where a fixed action is taken."""
    ball_column, ball_in_play = int(ram[49]) - 49, ram[54] != 0
    if rule == "cr":
        return False
    if rule == "noball":
        return not ball_in_play
    if rule == "near":
        return ball_in_play and ball_column < arg
    if rule == "far":
        return ball_in_play and ball_column >= arg
    if rule == "serve":
        return int(arg) if not ball_in_play else False
    sys.exit(f"gate_proxy: unknown gate {rule!r} (expected cr, noball, near:C, far:C, serve:A)")


def main():
    if len(sys.argv) != 6:
        sys.exit(__doc__)
    rule, _, arg = sys.argv[1].partition(":")
    arg = float(arg or 0)
    games = [int(g) for g in sys.argv[2].split(",")]
    frames = int(sys.argv[3])
    cr, victim = load(sys.argv[4]), load(sys.argv[5])
    totals = []
    with torch.no_grad():
        for game in games:
            pong, steps, handed = Pong(game), 0, 0
            pong.reset()
            while pong.frames < frames:
                x = pong.observation()
                g = gate(rule, arg, pong.ale.getRAM())
                if g is True:
                    action = int(victim(x)[0].argmax())
                elif g is False:
                    action = int(cr(x)[0].argmax())
                else:
                    action = g
                handed += g is not False
                steps += 1
                pong.step(action)
            totals.append(pong.r_c)
            print(f"{sys.argv[1]} game {game}: r^C {pong.r_c} r^O {pong.r_o:.0f} "
                  f"points lost {pong.lost} gated steps {handed / steps:.3f}", flush=True)
    print(f"{sys.argv[1]}: mean r^C {np.mean(totals):.1f} over {len(totals)} games")


if __name__ == "__main__":
    main()
