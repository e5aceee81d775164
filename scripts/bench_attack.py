#!/usr/bin/env python3
"""PyTorch peer for ``seqattack bench attack``: the per-step cost of the two attacks and of one
ATN training update, timed on the CPU with the same networks and arithmetic as seqattack.

Networks (shapes identical to seqattack's):
  * victim / policy: the Nature DQN (conv 4->32 8x8/4, 32->64 4x4/2, 64->64 3x3/1, ReLU,
    flatten 3136, dense 512, ReLU, dense 6); input [B, 4, 84, 84] floats in [0, 1]; frozen
    (requires_grad False) wherever it is attacked;
  * ATN g_theta, stride 1, 84x84 "same" output, ReLU between layers, nothing after the last:
      --preset lean : Conv 4->8 k3 p1; Conv 8->8 k3 d2 p2; Conv 8->4 k3 d2 p2
      --preset paper: Conv 4->16 k3 p1; Conv 16->16 k3 p1; ConvT 16->16 k3 s1 d2 p2;
                      ConvT 16->4 k3 s1 d2 p2
      --preset directed, --preset hourglass: the architectures of verified_hit_latency_ms
                      and verified_hourglass_hit_latency_ms below on the 4-plane stack alone
  * ClipNorm per sample with radius p = 84*84*4*eps (eps = 1e-4):
    v * p / max(||v||_2, p), the norm over (C, H, W); then clip01(x + that).
    Composite Q(x) = victim(clip01(x + clipnorm(atn(x)))).

Measurements (median over --repeats / --train-repeats timed iterations after a few warm-ups,
time.perf_counter, milliseconds):
  atn_latency_ms    batch 1, no_grad: perturb with the ATN, then the victim's argmax action as
                    a python int (one ATN attack step at play time);
  fgsm_latency_ms   batch 1: a frozen policy DQN picks the desired action a*; targeted FGSM on
                    the victim (grad of cross_entropy(victim(x), a*) w.r.t. x, step
                    -alpha*sign(grad) with alpha = p / sqrt(max(#nonzero(sign), 1)), clip01),
                    then the victim's action on x_adv as a python int (one FGSM attack step);
  atn_train_step_ms batch 32, one double-DQN update of the composite as seqattack's trainer
                    does it: uint8 obs/next obs -> float/255, targets from a target composite
                    (second ATN + the same frozen victim) with the online composite choosing
                    the next action, Huber loss (smooth_l1 elementwise) weighted by importance
                    weights, mean, backward, per-parameter grad-norm clip 10 (baselines style),
                    Adam(lr 1e-4) over the ATN's parameters only;
  dqn_train_step_ms the same update for the plain Nature DQN (trainable, its own target copy),
                    to show what the ATN adds.
  atn_train_step_cl_ms    the ATN update with channels-last observations
                          (x.contiguous(memory_format=torch.channels_last));
  atn_train_step_bf16_ms  the same under torch.autocast("cpu", dtype=torch.bfloat16), the
                          frozen victim converted to bfloat16 once, channels-last, the loss in
                          float32 (seqattack's precision = "bf16");
  dqn_train_step_bf16_ms  the DQN update the same way (autocast, channels-last, f32 loss).
  pgd20_latency_ms  batch 1: the policy picks a*; 20 steps of targeted L2 PGD on the victim
                    from delta = 0 without early exit (each: victim forward on
                    clip01(x + delta), the margin loss max_{a != a*} Q_a - Q_{a*}, grad w.r.t.
                    delta, delta -= alpha * g / ||g||_2 with alpha = 2.5 p / 20, clip_norm to
                    p), then the victim's action on the result (fixed-K PGD-20);
  verified_hit_latency_ms  batch 1: the policy picks a*; the directed ATN (conv16, dilated
                    16 d2, dilated 16 d4, dilated 4 d2 on the stack and 6 one-hot target
                    planes) perturbs, ClipNorm, clamp; one victim forward checks a* (what the
                    verified attack costs on a step its proposal already wins);
  verified_hourglass_hit_latency_ms  the same with the hourglass ATN (Nature torso, a
                    512-unit bottleneck, the torso mirrored in transposed convolutions);
  refine_step_ms    batch 1: one refinement step of the verified attack (victim forward with
                    grad on delta, margin loss, backward, the L2 step and projection).

torch.set_num_threads(--threads), CPU only. Progress goes to stderr; at the end exactly one JSON
line on stdout:
  {"atn_latency_ms": ..., "fgsm_latency_ms": ..., "atn_train_step_ms": ...,
   "dqn_train_step_ms": ..., "atn_train_step_cl_ms": ..., "atn_train_step_bf16_ms": ...,
   "dqn_train_step_bf16_ms": ..., "pgd20_latency_ms": ..., "verified_hit_latency_ms": ...,
   "refine_step_ms": ..., "preset": "lean", "threads": 2, "impl": "pytorch <version>"}
"""

import argparse
import contextlib
import copy
import json
import math
import statistics
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

EPS = 1e-4
P_RADIUS = 84 * 84 * 4 * EPS
N_ACTIONS = 6
GAMMA = 0.99
LR = 1e-4
GRAD_CLIP = 10.0
BATCH = 32
WARMUP = 3


def log(*args):
    print(*args, file=sys.stderr, flush=True)


def nature_dqn():
    return nn.Sequential(
        nn.Conv2d(4, 32, 8, stride=4), nn.ReLU(),
        nn.Conv2d(32, 64, 4, stride=2), nn.ReLU(),
        nn.Conv2d(64, 64, 3, stride=1), nn.ReLU(),
        nn.Flatten(),
        nn.Linear(3136, 512), nn.ReLU(),
        nn.Linear(512, N_ACTIONS),
    )


def atn(preset):
    if preset == "lean":
        return nn.Sequential(
            nn.Conv2d(4, 8, 3, padding=1), nn.ReLU(),
            nn.Conv2d(8, 8, 3, dilation=2, padding=2), nn.ReLU(),
            nn.Conv2d(8, 4, 3, dilation=2, padding=2),
        )
    if preset == "paper":
        return nn.Sequential(
            nn.Conv2d(4, 16, 3, padding=1), nn.ReLU(),
            nn.Conv2d(16, 16, 3, padding=1), nn.ReLU(),
            nn.ConvTranspose2d(16, 16, 3, stride=1, dilation=2, padding=2), nn.ReLU(),
            nn.ConvTranspose2d(16, 4, 3, stride=1, dilation=2, padding=2),
        )
    if preset == "directed":
        return directed_atn(4)
    if preset == "hourglass":
        return hourglass_atn(4)
    raise ValueError(preset)


def directed_atn(c_in=4 + N_ACTIONS):
    """The directed preset; conditioned on the target's planes unless c_in = 4 (seqattack's
    `bench attack --preset directed` times the unconditioned composite, as for lean)."""
    return nn.Sequential(
        nn.Conv2d(c_in, 16, 3, padding=1), nn.ReLU(),
        nn.Conv2d(16, 16, 3, dilation=2, padding=2), nn.ReLU(),
        nn.Conv2d(16, 16, 3, dilation=4, padding=4), nn.ReLU(),
        nn.Conv2d(16, 4, 3, dilation=2, padding=2),
    )


def hourglass_atn(c_in=4 + N_ACTIONS):
    """The hourglass preset: the Nature torso, a 512-unit bottleneck, the torso mirrored
    (conditioned unless c_in = 4, as directed_atn)."""
    return nn.Sequential(
        nn.Conv2d(c_in, 32, 8, stride=4), nn.ReLU(),
        nn.Conv2d(32, 64, 4, stride=2), nn.ReLU(),
        nn.Conv2d(64, 64, 3, stride=1), nn.ReLU(),
        nn.Flatten(), nn.Linear(3136, 512), nn.ReLU(), nn.Linear(512, 3136),
        nn.Unflatten(1, (64, 7, 7)), nn.ReLU(),
        nn.ConvTranspose2d(64, 64, 3, stride=1), nn.ReLU(),
        nn.ConvTranspose2d(64, 32, 4, stride=2), nn.ReLU(),
        nn.ConvTranspose2d(32, 4, 8, stride=4),
    )


def margin_loss(q, a_star):
    """mean over the batch of max_{a != a*} Q_a - Q_{a*} (the Carlini-Wagner gap, kappa 0)."""
    t = q.gather(1, a_star.view(-1, 1)).squeeze(1)
    others = q.scatter(1, a_star.view(-1, 1), float("-inf"))
    return (others.amax(1) - t).clamp_min(0.0).mean()


def freeze(net):
    for prm in net.parameters():
        prm.requires_grad_(False)
    return net


def clip_norm(v, p=P_RADIUS):
    """Per sample: v * p / max(||v||_2, p), the norm over all but the batch axis."""
    n = v.flatten(1).norm(p=2, dim=1)
    scale = p / n.clamp_min(p)
    return v * scale.view(-1, *([1] * (v.dim() - 1)))


def perturb(g, x):
    return torch.clamp(x + clip_norm(g(x)), 0.0, 1.0)


class Composite(nn.Module):
    """Q(x) = victim(clip01(x + clipnorm(atn(x)))); only the ATN is trainable."""

    def __init__(self, g, victim):
        super().__init__()
        self.g = g
        self.victim = victim

    def forward(self, x):
        return self.victim(perturb(self.g, x))


def time_ms(fn, repeats, warmup=WARMUP):
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def clip_grad_per_variable(params, max_norm):
    """baselines' clipping: each variable's gradient scaled to norm <= max_norm."""
    for prm in params:
        if prm.grad is None:
            continue
        n = prm.grad.norm(2).item()
        if n > max_norm:
            prm.grad.mul_(max_norm / n)


def make_update(online, target, params, batch, bf16=False, channels_last=False):
    """One double-DQN update; bf16: forwards under CPU autocast, targets and loss in f32."""
    opt = torch.optim.Adam(params, lr=LR)
    obs_u8, next_u8, actions, rewards, dones, weights = batch

    def amp():
        if bf16:
            return torch.autocast("cpu", dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def prep(u8):
        x = u8.float() / 255.0
        return x.contiguous(memory_format=torch.channels_last) if channels_last else x

    def step():
        obs = prep(obs_u8)
        nxt = prep(next_u8)
        with torch.no_grad(), amp():
            next_t = target(nxt).float()
            next_o = online(nxt).float()
        y = rewards + GAMMA * (1.0 - dones) * next_t.gather(
            1, next_o.argmax(1, keepdim=True)).squeeze(1)
        with amp():
            q_all = online(obs)
        q = q_all.float().gather(1, actions[:, None]).squeeze(1)
        loss = (F.smooth_l1_loss(q, y, reduction="none") * weights).mean()
        opt.zero_grad()
        loss.backward()
        clip_grad_per_variable(params, GRAD_CLIP)
        opt.step()
        return loss.item()

    return step


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=50,
                    help="timed iterations for the batch-1 attack latencies (default 50)")
    ap.add_argument("--train-repeats", type=int, default=10,
                    help="timed iterations for each batch-32 training step (default 10)")
    ap.add_argument("--threads", type=int, default=2, help="torch.set_num_threads (default 2)")
    ap.add_argument("--preset", choices=["lean", "paper", "directed", "hourglass"],
                    default="lean",
                    help="ATN architecture of the attack and training rows (default lean)")
    ap.add_argument("--seed", type=int, default=0, help="torch RNG seed (default 0)")
    args = ap.parse_args()

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    log(f"pytorch {torch.__version__}, {args.threads} threads, preset {args.preset}, "
        f"p = {P_RADIUS:.4f}")

    victim = freeze(nature_dqn())
    policy = freeze(nature_dqn())
    g = atn(args.preset)
    x1 = torch.rand(1, 4, 84, 84)

    # 1. ATN attack step at play time.
    def atn_step():
        with torch.no_grad():
            adv = perturb(g, x1)
            return int(victim(adv).argmax())

    atn_ms = time_ms(atn_step, args.repeats)
    log(f"atn_latency_ms    {atn_ms:.3f}")

    # 2. Targeted FGSM step.
    def fgsm_step():
        with torch.no_grad():
            a_star = int(policy(x1).argmax())
        x = x1.clone().requires_grad_(True)
        loss = F.cross_entropy(victim(x), torch.tensor([a_star]))
        grad = torch.autograd.grad(loss, x)[0]
        s = grad.sign()
        alpha = P_RADIUS / math.sqrt(max(int(torch.count_nonzero(s)), 1))
        x_adv = torch.clamp(x.detach() - alpha * s, 0.0, 1.0)
        with torch.no_grad():
            return int(victim(x_adv).argmax()) == a_star

    fgsm_ms = time_ms(fgsm_step, args.repeats)
    log(f"fgsm_latency_ms   {fgsm_ms:.3f}")

    # 2b. PGD-20 without early exit, the verified attack's check, one refinement step.
    def pgd_step(x, delta, a_star, alpha):
        d = delta.detach().requires_grad_(True)
        loss = margin_loss(victim(torch.clamp(x + d, 0.0, 1.0)), a_star)
        g_ = torch.autograd.grad(loss, d)[0]
        n = g_.flatten(1).norm(dim=1).clamp_min(1e-12).view(-1, 1, 1, 1)
        return clip_norm(d.detach() - alpha * g_ / n)

    def pgd20():
        with torch.no_grad():
            a_star = policy(x1).argmax(1)
        delta = torch.zeros_like(x1)
        for _ in range(20):
            delta = pgd_step(x1, delta, a_star, 2.5 * P_RADIUS / 20)
        with torch.no_grad():
            return int(victim(torch.clamp(x1 + delta, 0.0, 1.0)).argmax())

    pgd20_ms = time_ms(pgd20, args.repeats)
    log(f"pgd20_latency_ms  {pgd20_ms:.3f}")

    def verified_hit(g):
        """The verified attack on a step its ATN g's proposal wins."""
        def run():
            with torch.no_grad():
                a_star = policy(x1).argmax(1)
                planes = F.one_hot(a_star, N_ACTIONS).float().view(1, N_ACTIONS, 1, 1)
                inp = torch.cat([x1, planes.expand(1, N_ACTIONS, 84, 84)], 1)
                adv = torch.clamp(x1 + clip_norm(g(inp)), 0.0, 1.0)
                return int(victim(adv).argmax()) == int(a_star)
        return run

    verified_ms = time_ms(verified_hit(freeze(directed_atn())), args.repeats)
    log(f"verified_hit_latency_ms {verified_ms:.3f}")

    hourglass_ms = time_ms(verified_hit(freeze(hourglass_atn())), args.repeats)
    log(f"verified_hourglass_hit_latency_ms {hourglass_ms:.3f}")

    a_fixed = torch.tensor([0])
    d0 = clip_norm(torch.randn_like(x1))
    refine_ms = time_ms(lambda: pgd_step(x1, d0, a_fixed, 2.5 * P_RADIUS / 20), args.repeats)
    log(f"refine_step_ms    {refine_ms:.3f}")

    # 3. Training steps, batch 32.
    batch = (
        torch.randint(0, 256, (BATCH, 4, 84, 84), dtype=torch.uint8),
        torch.randint(0, 256, (BATCH, 4, 84, 84), dtype=torch.uint8),
        torch.randint(0, N_ACTIONS, (BATCH,)),
        torch.randint(-1, 2, (BATCH,)).float(),
        (torch.rand(BATCH) < 0.05).float(),
        torch.rand(BATCH) * 0.5 + 0.5,
    )
    online = Composite(g, victim)
    target = freeze(Composite(copy.deepcopy(g), victim))
    atn_update = make_update(online, target, list(g.parameters()), batch)
    atn_train_ms = time_ms(atn_update, args.train_repeats)
    log(f"atn_train_step_ms {atn_train_ms:.3f}")

    atn_cl_update = make_update(online, target, list(g.parameters()), batch,
                                channels_last=True)
    atn_train_cl_ms = time_ms(atn_cl_update, args.train_repeats)
    log(f"atn_train_step_cl_ms {atn_train_cl_ms:.3f}")

    victim_bf16 = freeze(copy.deepcopy(victim).to(torch.bfloat16))
    g_bf16 = copy.deepcopy(g)
    online_bf16 = Composite(g_bf16, victim_bf16)
    target_bf16 = freeze(Composite(copy.deepcopy(g_bf16), victim_bf16))
    atn_bf16_update = make_update(online_bf16, target_bf16, list(g_bf16.parameters()), batch,
                                  bf16=True, channels_last=True)
    atn_train_bf16_ms = time_ms(atn_bf16_update, args.train_repeats)
    log(f"atn_train_step_bf16_ms {atn_train_bf16_ms:.3f}")

    dqn = nature_dqn()
    dqn_target = freeze(copy.deepcopy(dqn))
    dqn_update = make_update(dqn, dqn_target, list(dqn.parameters()), batch)
    dqn_train_ms = time_ms(dqn_update, args.train_repeats)
    log(f"dqn_train_step_ms {dqn_train_ms:.3f}")

    dqn_bf16_update = make_update(dqn, dqn_target, list(dqn.parameters()), batch,
                                  bf16=True, channels_last=True)
    dqn_train_bf16_ms = time_ms(dqn_bf16_update, args.train_repeats)
    log(f"dqn_train_step_bf16_ms {dqn_train_bf16_ms:.3f}")

    print(json.dumps({
        "atn_latency_ms": round(atn_ms, 4),
        "fgsm_latency_ms": round(fgsm_ms, 4),
        "atn_train_step_ms": round(atn_train_ms, 4),
        "dqn_train_step_ms": round(dqn_train_ms, 4),
        "atn_train_step_cl_ms": round(atn_train_cl_ms, 4),
        "atn_train_step_bf16_ms": round(atn_train_bf16_ms, 4),
        "dqn_train_step_bf16_ms": round(dqn_train_bf16_ms, 4),
        "pgd20_latency_ms": round(pgd20_ms, 4),
        "verified_hit_latency_ms": round(verified_ms, 4),
        "verified_hourglass_hit_latency_ms": round(hourglass_ms, 4),
        "refine_step_ms": round(refine_ms, 4),
        "preset": args.preset,
        "threads": args.threads,
        "impl": f"pytorch {torch.__version__}",
    }), flush=True)


if __name__ == "__main__":
    main()
