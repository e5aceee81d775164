#!/usr/bin/env python3
"""PyTorch peer for ``seqattack bench dqn``: a CleanRL-style (cleanrl/dqn_atari.py) DQN on Pong
with the same hyperparameters as seqattack's trainer, timed end to end on the CPU.

Environment: ``gym.make("PongNoFrameskip-v4")`` + ``AtariPreprocessing(noop_max=30,
frame_skip=4, screen_size=84, grayscale_obs=True)`` + ``FrameStackObservation(4)``; rewards
clipped to their sign. The observations are kept as uint8 (``scale_obs=False``) and the network
divides by 255, as CleanRL does; this is numerically the same as ``scale_obs=True``.

Agent (OpenAI baselines' deepq defaults as used by the paper):
  * the Nature DQN (conv 32 8x8/4, 64 4x4/2, 64 3x3/1, ReLU, dense 512, 6 outputs), or with
    --dueling a dueling head: advantage stream dense 512 -> 6, value stream dense 512 -> 1,
    Q = V + A - mean(A);
  * Adam (lr 1e-4, torch defaults otherwise), gamma 0.99, batch 32, Huber loss
    (smooth_l1 elementwise, weighted by importance weights, mean), global grad-norm clip 10;
  * double-Q targets, target sync every 1000 agent steps, one update every 4 agent steps after
    --learning-starts;
  * prioritized replay (alpha 0.6, beta 0.4 -> 1 linearly over the run, numpy sum/min trees,
    stratified proportional sampling as in baselines, new priority |TD| + 1e-6, new transitions
    get the running max priority) or uniform replay with --uniform; capacity 100 000 transitions
    of uint8 4x84x84 obs and next obs (memory is touched lazily: ~56 KB per stored transition);
  * epsilon 1 -> 0.01 linearly over the first 10 % of the steps.
  torch.set_num_threads(2), CPU only.
  With --bf16 (seqattack's precision = "bf16"): every forward pass (acting, targets, the
  update) under torch.autocast("cpu", dtype=torch.bfloat16) on channels-last observations;
  TD targets and the loss in float32, float32 weights and Adam.

Progress goes to stderr; at the end exactly one JSON line on stdout:
  {"steps": N, "seconds": ..., "steps_per_s": ..., "updates": ..., "impl": "pytorch <version>"}
"""

import argparse
import json
import random
import sys
import time

import numpy as np


class SumMinTree:
    """Sum and min segment trees over ``capacity`` leaves, vectorised with numpy."""

    def __init__(self, capacity):
        size = 1
        while size < capacity:
            size *= 2
        self.size = size
        self.sum = np.zeros(2 * size, dtype=np.float64)
        self.min = np.full(2 * size, np.inf, dtype=np.float64)

    def update(self, idx, values):
        idx = np.asarray(idx, dtype=np.int64) + self.size
        self.sum[idx] = values
        self.min[idx] = values
        idx = np.unique(idx // 2)
        while idx[0] >= 1:
            self.sum[idx] = self.sum[2 * idx] + self.sum[2 * idx + 1]
            self.min[idx] = np.minimum(self.min[2 * idx], self.min[2 * idx + 1])
            if idx[0] == 1:
                break
            idx = np.unique(idx // 2)

    def total(self):
        return self.sum[1]

    def min_value(self):
        return self.min[1]

    def find_prefixsum(self, mass):
        """Leaf index i with sum(leaves[:i]) <= mass < sum(leaves[:i+1]), per element of mass."""
        mass = np.array(mass, dtype=np.float64)
        idx = np.ones(mass.shape, dtype=np.int64)
        while idx[0] < self.size:
            left = self.sum[2 * idx]
            go_left = left > mass
            mass = np.where(go_left, mass, mass - left)
            idx = np.where(go_left, 2 * idx, 2 * idx + 1)
        return idx - self.size


class Replay:
    def __init__(self, capacity, obs_shape, prioritized, alpha, rng):
        self.capacity = capacity
        self.obs = np.zeros((capacity, *obs_shape), dtype=np.uint8)
        self.next_obs = np.zeros((capacity, *obs_shape), dtype=np.uint8)
        self.actions = np.zeros(capacity, dtype=np.int64)
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self.dones = np.zeros(capacity, dtype=np.float32)
        self.pos = 0
        self.n = 0
        self.rng = rng
        self.prioritized = prioritized
        self.alpha = alpha
        if prioritized:
            self.tree = SumMinTree(capacity)
            self.max_priority = 1.0

    def add(self, obs, next_obs, action, reward, done):
        i = self.pos
        self.obs[i] = obs
        self.next_obs[i] = next_obs
        self.actions[i] = action
        self.rewards[i] = reward
        self.dones[i] = done
        if self.prioritized:
            self.tree.update([i], [self.max_priority ** self.alpha])
        self.pos = (i + 1) % self.capacity
        self.n = min(self.n + 1, self.capacity)

    def sample(self, batch, beta):
        if self.prioritized:
            total = self.tree.total()
            seg = total / batch
            mass = (self.rng.random(batch) + np.arange(batch)) * seg
            idx = np.minimum(self.tree.find_prefixsum(mass), self.n - 1)
            p_min = self.tree.min_value() / total
            max_w = (p_min * self.n) ** (-beta)
            p = self.tree.sum[idx + self.tree.size] / total
            weights = ((p * self.n) ** (-beta) / max_w).astype(np.float32)
        else:
            idx = self.rng.integers(0, self.n, batch)
            weights = np.ones(batch, dtype=np.float32)
        return idx, (self.obs[idx], self.next_obs[idx], self.actions[idx], self.rewards[idx],
                     self.dones[idx], weights)

    def update_priorities(self, idx, td_abs):
        pr = td_abs.astype(np.float64) + 1e-6
        self.tree.update(idx, pr ** self.alpha)
        self.max_priority = max(self.max_priority, float(pr.max()))


def make_env(seed):
    import ale_py
    import gymnasium as gym
    from gymnasium.wrappers import AtariPreprocessing, FrameStackObservation

    gym.register_envs(ale_py)
    env = gym.make("PongNoFrameskip-v4")
    env = AtariPreprocessing(env, noop_max=30, frame_skip=4, screen_size=84,
                             grayscale_obs=True, scale_obs=False)
    env = FrameStackObservation(env, stack_size=4)
    env.action_space.seed(seed)
    return env


def build_net(n_actions, dueling):
    import torch
    from torch import nn

    def nature_torso():
        """conv 32 8x8/4, 64 4x4/2, 64 3x3/1 with ReLUs, flattened to 3136 features."""
        return nn.Sequential(
            nn.Conv2d(4, 32, 8, stride=4), nn.ReLU(),
            nn.Conv2d(32, 64, 4, stride=2), nn.ReLU(),
            nn.Conv2d(64, 64, 3, stride=1), nn.ReLU(),
            nn.Flatten())

    class NatureQ(nn.Module):
        """The Nature DQN: torso, dense 512, one output per action."""

        def __init__(self):
            super().__init__()
            self.torso = nature_torso()
            self.head = nn.Sequential(nn.Linear(3136, 512), nn.ReLU(), nn.Linear(512, n_actions))

        def forward(self, x):
            return self.head(self.torso(x.float() / 255.0))

    class DuelingQ(nn.Module):
        def __init__(self):
            super().__init__()
            self.torso = nature_torso()
            self.adv = nn.Sequential(nn.Linear(3136, 512), nn.ReLU(), nn.Linear(512, n_actions))
            self.val = nn.Sequential(nn.Linear(3136, 512), nn.ReLU(), nn.Linear(512, 1))

        def forward(self, x):
            h = self.torso(x.float() / 255.0)
            a = self.adv(h)
            return self.val(h) + a - a.mean(dim=1, keepdim=True)

    return DuelingQ() if dueling else NatureQ()


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--steps", type=int, default=50_000, help="agent steps (4 emulator frames each)")
    p.add_argument("--learning-starts", type=int, default=10_000,
                   help="agent steps of pure collection before the first update")
    p.add_argument("--seed", type=int, default=0, help="seed for env, numpy, torch, python")
    p.add_argument("--uniform", action="store_true", help="uniform instead of prioritized replay")
    p.add_argument("--buffer-size", type=int, default=100_000, help="replay capacity (default 100000)")
    p.add_argument("--threads", type=int, default=2, help="torch.set_num_threads (default 2)")
    p.add_argument("--dueling", action="store_true", help="dueling head instead of the Nature head")
    p.add_argument("--bf16", action="store_true",
                   help="bfloat16 autocast forwards, channels-last, f32 loss and weights")
    args = p.parse_args()

    import torch
    import torch.nn.functional as F

    torch.set_num_threads(args.threads)
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)

    gamma, batch, lr = 0.99, 32, 1e-4
    train_freq, target_freq, clip = 4, 1000, 10.0
    eps_start, eps_end, eps_frac = 1.0, 0.01, 0.10
    alpha, beta0 = 0.6, 0.4

    env = make_env(args.seed)
    n_actions = env.action_space.n
    q = build_net(n_actions, args.dueling)
    target = build_net(n_actions, args.dueling)
    target.load_state_dict(q.state_dict())
    opt = torch.optim.Adam(q.parameters(), lr=lr)
    rb = Replay(args.buffer_size, env.observation_space.shape, not args.uniform, alpha, rng)

    import contextlib

    def amp():
        if args.bf16:
            return torch.autocast("cpu", dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def net_in(x):
        return x.contiguous(memory_format=torch.channels_last) if args.bf16 else x

    obs, _ = env.reset(seed=args.seed)
    updates = 0
    episodes, ep_ret, returns = 0, 0.0, []
    report_every = max(1000, args.steps // 10)
    explore_steps = eps_frac * args.steps
    t0 = time.perf_counter()
    for step in range(args.steps):
        eps = max(eps_end, eps_start + (eps_end - eps_start) * step / explore_steps)
        if rng.random() < eps:
            action = int(rng.integers(0, n_actions))
        else:
            with torch.no_grad(), amp():
                x = net_in(torch.from_numpy(np.asarray(obs)).unsqueeze(0))
                action = int(q(x).argmax(1).item())
        next_obs, reward, term, trunc, _ = env.step(action)
        ep_ret += float(reward)
        rb.add(obs, next_obs, action, np.sign(reward), float(term))
        if term or trunc:
            episodes += 1
            returns.append(ep_ret)
            ep_ret = 0.0
            obs, _ = env.reset()
        else:
            obs = next_obs

        if step > args.learning_starts:
            if step % train_freq == 0:
                beta = beta0 + (1.0 - beta0) * step / args.steps
                idx, (o, no, a, r, d, w) = rb.sample(batch, beta)
                o, no = net_in(torch.from_numpy(o)), net_in(torch.from_numpy(no))
                a, r = torch.from_numpy(a), torch.from_numpy(r)
                d, w = torch.from_numpy(d), torch.from_numpy(w)
                with torch.no_grad(), amp():
                    best = q(no).argmax(1, keepdim=True)
                    q_next = target(no).float().gather(1, best).squeeze(1)
                y = r + gamma * q_next * (1.0 - d)
                with amp():
                    q_all = q(o)
                q_sa = q_all.float().gather(1, a.unsqueeze(1)).squeeze(1)
                td = q_sa - y
                loss = (w * F.smooth_l1_loss(q_sa, y, reduction="none")).mean()
                opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(q.parameters(), clip)
                opt.step()
                updates += 1
                if rb.prioritized:
                    rb.update_priorities(idx, td.detach().abs().numpy())
            if step % target_freq == 0:
                target.load_state_dict(q.state_dict())

        if (step + 1) % report_every == 0:
            el = time.perf_counter() - t0
            last = np.mean(returns[-10:]) if returns else float("nan")
            print(f"[bench_dqn] step {step + 1}/{args.steps} {(step + 1) / el:.0f} steps/s "
                  f"updates {updates} eps {eps:.3f} episodes {episodes} ret(last10) {last:.1f}",
                  file=sys.stderr, flush=True)
    seconds = time.perf_counter() - t0
    env.close()
    print(json.dumps({"steps": args.steps, "seconds": round(seconds, 3),
                      "steps_per_s": round(args.steps / seconds, 2), "updates": updates,
                      "precision": "bf16" if args.bf16 else "fp32",
                      "impl": f"pytorch {torch.__version__}"}))


if __name__ == "__main__":
    main()
