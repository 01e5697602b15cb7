#!/usr/bin/env python3
"""The PPO + PPL-Net update of `learner bench` in PyTorch, as the anchor it is compared with.

The same graph (SPEC §4 paper sizes: estimator 210→256→128→29, decoder 29→64→128→42, ground and
space encoders 720→256→128→187 / →90, feature encoder 277→128→20, actor 74→512→256→128→12,
critic 350→512→256→128→1, ELU), the same composite loss (clipped surrogate, clipped value
loss, entropy, eq. 7's BCE + three MSEs), the same batch (2048 envs × 24 steps of synthetic
data, 5 epochs × 4 minibatches, Adam, gradient-norm clip 1.0), the same extra passes (the
critic over the whole batch for GAE, π_old over the whole batch), on `--threads` threads.
Once in f32 and once under CPU autocast to bf16 (PyTorch's mixed precision: bf16 GEMM operands,
f32 master weights and optimiser state).

    python3 ops/pytorch_update_bench.py --json          # after: pip install torch

Prints one JSON line: samples × epochs / s of each update and its seconds, as
`learner bench --json` names them (`ppo_update_samples_per_s`, `..._bf16`, `crawl_learn_s`,
`crawl_learn_s_bf16` for the 1024 × 24 crawl batch). Timing does not depend on the values.
"""

import argparse
import json
import time

import torch
from torch import nn

HISTORY, PROPRIO, COMMAND, PRIVILEGED, SCAN = 210, 42, 3, 28, 720
ESTIMATE, LATENT, GROUND, SPACE, JOINTS = 29, 20, 187, 90, 12


def mlp(sizes):
    layers = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i + 2 < len(sizes):
            layers.append(nn.ELU())
    return nn.Sequential(*layers)


class PplNetworks(nn.Module):
    def __init__(self):
        super().__init__()
        self.estimator = mlp([HISTORY, 256, 128, ESTIMATE])
        self.decoder = mlp([ESTIMATE, 64, 128, PROPRIO])
        self.ground_encoder = mlp([SCAN, 256, 128, GROUND])
        self.space_encoder = mlp([SCAN, 256, 128, SPACE])
        self.feature_encoder = mlp([GROUND + SPACE, 128, LATENT])
        self.actor = mlp([PROPRIO + COMMAND + ESTIMATE, 512, 256, 128, JOINTS])
        self.critic = mlp([PROPRIO + COMMAND + PRIVILEGED + GROUND + SPACE, 512, 256, 128, 1])
        self.log_std = nn.Parameter(torch.zeros(JOINTS))

    def estimate(self, history):
        e = self.estimator(history)
        return torch.cat([e[:, :3], torch.sigmoid(e[:, 3:9]), e[:, 9:]], dim=1), e

    def policy_mean(self, history, proprio, command):
        estimate, raw = self.estimate(history)
        return self.actor(torch.cat([proprio, command, estimate], dim=1)), estimate, raw

    def value(self, proprio, privileged, ground_scan, space_scan, command):
        z_g, z_o = self.ground_encoder(ground_scan), self.space_encoder(space_scan)
        return self.critic(torch.cat([proprio, command, privileged, z_g, z_o], dim=1)), z_g, z_o


def synthetic_batch(envs, steps, seed):
    g = torch.Generator().manual_seed(seed)
    n = envs * steps

    def uniform(*shape, low=-1.0, high=1.0):
        return torch.rand(*shape, generator=g) * (high - low) + low

    return {
        "history": uniform(n, HISTORY),
        "proprio": uniform(n, PROPRIO),
        "command": uniform(n, COMMAND),
        "privileged": uniform(n, PRIVILEGED, low=0.0),
        "ground_scan": uniform(n, SCAN, low=0.1),
        "space_scan": uniform(n, SCAN, low=0.1),
        "actions": uniform(n, JOINTS, low=-1.5, high=1.5),
        "rewards": uniform(n, low=-0.1, high=0.1),
        "dones": (torch.arange(n) % 997 == 0).float(),
        "next_proprio": uniform(n, PROPRIO),
        "velocity": uniform(n, 3),
        "collision": (uniform(n, 6) > 0).float(),
        "envs": envs,
        "steps": steps,
    }


def gae(values, rewards, dones, envs, steps, gamma=0.99, lam=0.95):
    values, rewards, dones = (x.view(steps, envs) for x in (values, rewards, dones))
    advantages = torch.zeros_like(values)
    last = torch.zeros(envs)
    for t in reversed(range(steps)):
        next_value = values[t + 1] if t + 1 < steps else values[t]
        delta = rewards[t] + gamma * next_value * (1 - dones[t]) - values[t]
        last = delta + gamma * lam * (1 - dones[t]) * last
        advantages[t] = last
    returns = advantages + values
    return advantages.view(-1), returns.view(-1)


def update(net, optimizer, batch, autocast, epochs=5, minibatches=4, clip=0.2):
    n = batch["history"].shape[0]
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
        values = torch.cat([
            net.value(batch["proprio"][s:s + 2048], batch["privileged"][s:s + 2048],
                      batch["ground_scan"][s:s + 2048], batch["space_scan"][s:s + 2048],
                      batch["command"][s:s + 2048])[0].float().squeeze(1)
            for s in range(0, n, 2048)])
        old_means = torch.cat([
            net.policy_mean(batch["history"][s:s + 2048], batch["proprio"][s:s + 2048],
                            batch["command"][s:s + 2048])[0].float()
            for s in range(0, n, 2048)])
        std = net.log_std.exp()
        old_log_probs = torch.distributions.Normal(old_means, std).log_prob(batch["actions"]).sum(1)
    advantages, returns = gae(values, batch["rewards"], batch["dones"], batch["envs"], batch["steps"])
    advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    size = n // minibatches
    for _ in range(epochs):
        order = torch.randperm(n)
        for m in range(minibatches):
            idx = order[m * size:(m + 1) * size]
            b = {k: v[idx] for k, v in batch.items() if torch.is_tensor(v)}
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
                mean, estimate, raw = net.policy_mean(b["history"], b["proprio"], b["command"])
                value, z_g, z_o = net.value(b["proprio"], b["privileged"], b["ground_scan"],
                                            b["space_scan"], b["command"])
                z_l = net.feature_encoder(torch.cat([z_g, z_o], dim=1))
                reconstruction = net.decoder(estimate)
            mean, value = mean.float(), value.float().squeeze(1)
            dist = torch.distributions.Normal(mean, net.log_std.exp())
            log_prob = dist.log_prob(b["actions"]).sum(1)
            ratio = torch.exp(log_prob - old_log_probs[idx])
            adv = advantages[idx]
            surrogate = torch.max(-adv * ratio, -adv * ratio.clamp(1 - clip, 1 + clip)).mean()
            old_v, ret = values[idx], returns[idx]
            clipped_v = old_v + (value - old_v).clamp(-clip, clip)
            value_loss = torch.max((value - ret) ** 2, (clipped_v - ret) ** 2).mean()
            entropy = dist.entropy().sum(1).mean()
            raw = raw.float()
            estimator_loss = (
                nn.functional.binary_cross_entropy_with_logits(raw[:, 3:9], b["collision"])
                + nn.functional.mse_loss(raw[:, :3], b["velocity"])
                + nn.functional.mse_loss(raw[:, 9:], z_l.float())
                + nn.functional.mse_loss(reconstruction.float(), b["next_proprio"]))
            loss = surrogate + value_loss - 0.01 * entropy + estimator_loss
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(net.parameters(), 1.0)
            optimizer.step()
    return n // minibatches * minibatches * epochs


def timed(net, optimizer, batch, autocast):
    update(net, optimizer, batch, autocast)  # warm-up: allocator, kernels
    started = time.perf_counter()
    passes = update(net, optimizer, batch, autocast)
    seconds = time.perf_counter() - started
    return passes / seconds, seconds


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--json", action="store_true", help="print one JSON line")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(1)
    net = PplNetworks()
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-3)
    batch = synthetic_batch(2048, 24, 2)
    crawl = synthetic_batch(1024, 24, 3)
    figures = {"torch_version": torch.__version__, "threads": args.threads,
               "bf16_supported": torch.backends.mkldnn.is_available()}
    for name, autocast in (("", False), ("_bf16", True)):
        rate, seconds = timed(net, optimizer, batch, autocast)
        figures["ppo_update_samples_per_s" + name] = rate
        figures["update_s" + name] = seconds
        started = time.perf_counter()
        update(net, optimizer, crawl, autocast)
        figures["crawl_learn_s" + name] = time.perf_counter() - started
    if args.json:
        print(json.dumps(figures))
    else:
        for key, value in figures.items():
            print(f"{key:32} {value}")


if __name__ == "__main__":
    main()
