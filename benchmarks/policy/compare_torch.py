#!/usr/bin/python3
"""Side-by-side timing of failbank's MlpFlowPolicy and the same network in PyTorch (CPU).

Runs build-*/benchmarks/policy/bench_policy (Google Benchmark, JSON output) and then the identical
network in PyTorch, with the same thread count (1 by default: our code is single-threaded):

  network   z0 = [obs 16 | sincos(τ) 32 | x_τ 10·8] → Linear 128→256 → SiLU → (256→256 → SiLU)
            × (depth − 1) → 256→80, depth 2 by default (--depth n; passed to bench_policy as
            FAILBANK_BENCH_DEPTH); LoRA rank 32, α 32 on every linear layer (frozen base)
  step      batch 32: forward, weighted first-action flow loss, backward (LoRA only),
            global-norm clip 1.0, AdamW(0.9, 0.95, eps 1e-8, wd 1e-10)
  sample    one chunk: 10 Euler steps, batch 1, no grad (adapter attached and folded)

Usage: /usr/bin/python3 benchmarks/policy/compare_torch.py --bench build-update/benchmarks/policy/bench_policy
"""
import argparse
import json
import math
import os
import statistics
import subprocess
import time

import torch

OBS, TEMB, H, D, WIDTH, DEPTH, RANK, ALPHA, B = 16, 32, 10, 8, 256, 2, 32, 32.0, 32


class LoraLinear(torch.nn.Module):
    def __init__(self, fan_in, fan_out):
        super().__init__()
        self.w = torch.nn.Parameter(torch.randn(fan_in, fan_out) / math.sqrt(fan_in), requires_grad=False)
        self.b = torch.nn.Parameter(torch.zeros(fan_out), requires_grad=False)
        self.a = torch.nn.Parameter(torch.randn(fan_in, RANK) * 0.01)
        self.bb = torch.nn.Parameter(torch.randn(RANK, fan_out) * 0.01)
        self.scale = ALPHA / RANK
        self.folded = False

    def forward(self, z):
        y = torch.addmm(self.b, z, self.w)
        if not self.folded:
            y = y + self.scale * ((z @ self.a) @ self.bb)
        return y

    def fold(self):
        with torch.no_grad():
            self.w += self.scale * (self.a @ self.bb)
        self.folded = True


class MlpFlow(torch.nn.Module):
    def __init__(self):
        super().__init__()
        dims = [OBS + TEMB + H * D] + [WIDTH] * DEPTH + [H * D]
        self.layers = torch.nn.ModuleList(LoraLinear(i, o) for i, o in zip(dims[:-1], dims[1:]))
        half = TEMB // 2
        frac = torch.linspace(0.0, 1.0, half)
        period = 4e-3 * (4.0 / 4e-3) ** frac
        self.register_buffer("inv_period", 2 * math.pi / period)

    def temb(self, tau):
        ang = tau[:, None] * self.inv_period[None, :]
        return torch.cat([torch.sin(ang), torch.cos(ang)], dim=-1)

    def forward(self, obs, x, tau):
        z = torch.cat([obs, self.temb(tau), x], dim=-1)
        for i, layer in enumerate(self.layers):
            z = layer(z)
            if i < len(self.layers) - 1:
                z = torch.nn.functional.silu(z)
        return z


def median_us(fn, warmup, reps, inner):
    """Median over `reps` of the mean time per call, as (wall µs, CPU µs). CPU time is the fair
    figure on a shared machine (other processes inflate wall time for both sides alike)."""
    for _ in range(warmup):
        fn()
    wall, cpu = [], []
    for _ in range(reps):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(inner):
            fn()
        wall.append((time.perf_counter() - t0) / inner * 1e6)
        cpu.append((time.process_time() - c0) / inner * 1e6)
    return statistics.median(wall), statistics.median(cpu)


def torch_numbers(reps):
    torch.manual_seed(0)
    model = MlpFlow()
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=3e-5, betas=(0.9, 0.95), eps=1e-8, weight_decay=1e-10)
    obs = torch.randn(B, OBS)
    a = torch.randn(B, H * D)
    eps = torch.randn(B, H * D)
    tau = torch.distributions.Beta(1.5, 1.0).sample((B,)) * 0.999 + 0.001
    w = torch.zeros(B)
    w[::3] = 1.0

    def step():
        xt = tau[:, None] * eps + (1 - tau[:, None]) * a
        u = eps - a
        v = model(obs, xt, tau)
        ell = ((v - u) ** 2).view(B, H, D).mean(-1)  # [B, H]
        loss = (w * ell[:, 0]).sum() / torch.clamp(w.sum(), min=1.0)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()

    step_us = median_us(step, 20, reps, 200)
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(800):
        step()
    update800_us = ((time.perf_counter() - t0) * 1e6, (time.process_time() - c0) * 1e6)

    o1 = torch.randn(1, OBS)
    n1 = torch.randn(1, H * D)

    def sample():
        with torch.no_grad():
            x = n1.clone()
            for i in range(10):
                t = torch.full((1,), 1.0 - i / 10)
                x = x - 0.1 * model(o1, x, t)
        return x

    sample_adapter_us = median_us(sample, 50, reps, 500)
    for layer in model.layers:
        layer.fold()
    sample_folded_us = median_us(sample, 50, reps, 500)
    return step_us, sample_adapter_us, sample_folded_us, update800_us


def ours(bench, reps, depth):
    env = dict(os.environ, FAILBANK_BENCH_DEPTH=str(depth))
    out = subprocess.run([bench, "--benchmark_format=json", f"--benchmark_repetitions={reps}",
                          "--benchmark_report_aggregates_only=true"], check=True, capture_output=True, text=True, env=env)
    rows = {}
    for b in json.loads(out.stdout)["benchmarks"]:
        if b.get("aggregate_name") != "median":
            continue
        scale = {"us": 1.0, "ms": 1e3, "ns": 1e-3}[b["time_unit"]]
        rows[b["run_name"]] = (b["real_time"] * scale, b["cpu_time"] * scale)  # microseconds
    return rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bench", required=True, help="path to bench_policy")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--depth", type=int, default=2)
    args = ap.parse_args()
    global DEPTH
    DEPTH = args.depth
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}; ours single-threaded")
    print(f"network: width {WIDTH}, depth {DEPTH}, horizon {H}, model dim {D}, LoRA rank {RANK}, batch {B}")
    mine = ours(args.bench, args.reps, DEPTH)
    t_step, t_sa, t_sf, t_800 = torch_numbers(args.reps)

    def get(name):
        return mine.get(name, (float("nan"), float("nan")))

    rows = [
        ("LoRA train step, batch 32 (float32)", get("BM_LoraTrainStep<float>"), t_step),
        ("LoRA train step, batch 32 (ours double)", get("BM_LoraTrainStep<double>"), t_step),
        ("sampled chunk, 10 Euler steps, adapter (float32)", get("BM_SampleChunk<float>/0"), t_sa),
        ("sampled chunk, 10 Euler steps, folded (float32)", get("BM_SampleChunk<float>/1"), t_sf),
        ("sampled chunk, folded (ours double)", get("BM_SampleChunk<double>/1"), t_sf),
        ("800 steps (float32) [ours: whole guarded update()]", get("BM_Update800<float>/iterations:1"), t_800),
    ]
    print(f"{'benchmark':58s} {'ours wall':>12s} {'torch wall':>12s} {'ours cpu':>12s} {'torch cpu':>12s} {'cpu speed-up':>12s}")
    for name, a, b in rows:
        print(f"{name:58s} {a[0]:10.1f}us {b[0]:10.1f}us {a[1]:10.1f}us {b[1]:10.1f}us {b[1] / a[1]:11.2f}x")


if __name__ == "__main__":
    main()
