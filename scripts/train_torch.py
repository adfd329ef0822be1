#!/usr/bin/python3
"""Reference PyTorch trainer for a `failbank export` (Debian python3-torch and python3-numpy only).

It reads the export (export.safetensors + index.json), loads a small flow policy saved by the C++
MlpFlowPolicy (failbank.MlpFlowPolicy/v1 safetensors: layers.<l>.weight [in, out], layers.<l>.bias),
and fits LoRA on every linear layer with the weighted first-k flow-matching loss of paper Eq. 4:

    l[b,h] = mean_d (v(x_tau, tau | o)[h, d] - (eps - a)[h, d])^2,  x_tau = tau*eps + (1 - tau)*a
    L      = sum_b sum_{h<k} w_b l[b,h] / den
    den    = max(1, sum_bank w * min(k, H)) * B / N   (bank normaliser, the paper; default)
             max(1, sum_batch w * min(k, H))          (--normaliser batch, the release)

with the paper's recipe (App. E.1): AdamW (0.9, 0.95, eps 1e-8, wd 1e-10), warmup-cosine (20 warmup
steps to the peak, cosine to end at step 400, then flat), global-norm clipping 1.0, tau ~
0.999*Beta(1.5, 1) + 0.001.

Batches come from the library's positive-anchored sampler (bank/batch_sampler.hpp, the release's
sampler): per epoch of ceil(N/B) batches, batch i = the (i mod P)-th of a permutation of the P
positive-weight rows + B-1 rows from a permutation of all N rows (redrawn when it runs out), then
shuffled; --replay-epochs restarts every epoch from epoch 0's state (the release's quirk). Its
random stream is the library's Rng (xoshiro256** seeded by splitmix64) forked with stream 2 of
Rng(--seed), as update::update forks it, so the batch order equals the C++ update's bit for bit
(`train_torch.py batches` prints it). Init and loss noise come from torch's generator.

Validation as the C++ update (update/update.hpp, paper App. E.7): every --validation-interval steps
and at the last step (0: the last step only) the candidate is evaluated on V (weighted first-k loss
with V as its own batch, full-chunk flow loss, first actions); a point is accepted when its flow
ratio to the reference <= 1.10 and its first-action drift <= 0.05, it improves when accepted with a
lower weighted loss than the best so far, and training stops early after --patience consecutive
non-improving points. The best accepted point's adapter is kept (the last point's if none passed).

Outputs on the fixed held-out batch V (heldout/*, its fixed noise): `flow_loss` [B, H] and
`first_actions` [B, D] (10-step Euler from heldout/sampling_noise), for the candidate (at its kept
point) and the reference, which `failbank guard EXPORT --candidate ... --reference ...` turns into
the verdict; train_log.json lists every validation point.

  train_torch.py train   EXPORT --policy P.safetensors --out DIR [--steps 800] [--rank 32]
                         [--validation-interval 0] [--patience 99] ...
  train_torch.py parity  EXPORT --policy P.safetensors --out parity.json
  train_torch.py batches EXPORT --out batches.json [--seed 0] [--batch 32] [--count 25] [--replay-epochs]
"""
import argparse
import json
import math
import os
import struct
import sys

import numpy as np
import torch

torch.set_default_dtype(torch.float64)


# ---- safetensors (F32/F64), written from the format's spec ----------------------------------------
def read_safetensors(path):
    raw = open(path, "rb").read()
    n = struct.unpack("<Q", raw[:8])[0]
    head = json.loads(raw[8:8 + n])
    meta = head.pop("__metadata__", {})
    out = {}
    for name, e in head.items():
        dt = {"F64": "<f8", "F32": "<f4"}[e["dtype"]]
        s, t = e["data_offsets"]
        a = np.frombuffer(raw[8 + n + s:8 + n + t], dtype=dt).reshape(e["shape"])
        out[name] = torch.from_numpy(a.astype("<f8"))
    return out, meta


def write_safetensors(path, tensors, metadata=None):
    header, blobs, off = {}, [], 0
    for name in sorted(tensors):
        a = np.ascontiguousarray(tensors[name].detach().cpu().numpy().astype("<f8"))
        b = a.tobytes()
        header[name] = {"dtype": "F64", "shape": list(a.shape), "data_offsets": [off, off + len(b)]}
        blobs.append(b)
        off += len(b)
    if metadata:
        header["__metadata__"] = metadata
    h = json.dumps(header).encode()
    h += b" " * ((8 - len(h) % 8) % 8)
    tmp = path + ".tmp"
    with open(tmp, "wb") as f:
        f.write(struct.pack("<Q", len(h)) + h + b"".join(blobs))
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


# ---- the flow policy (the C++ MlpFlowPolicy's architecture) ----------------------------------------
class FlowMlp(torch.nn.Module):
    def __init__(self, tensors, meta):
        super().__init__()
        if meta.get("format") != "failbank.MlpFlowPolicy/v1":
            raise ValueError("not a failbank.MlpFlowPolicy/v1 file")
        self.meta = dict(meta)
        self.obs_dim = int(meta["observation_dim"])
        self.depth = int(meta["depth"])
        self.horizon = int(meta["horizon"])
        self.model_dim = int(meta["model_dim"])
        self.emb_dim = int(meta["time_embedding_dim"])
        self.steps = int(meta["num_sampling_steps"])
        half = self.emb_dim // 2
        lo, hi = float(meta["min_period"]), float(meta["max_period"])
        frac = torch.arange(half, dtype=torch.float64) / max(half - 1, 1)
        self.register_buffer("inv_period", 1.0 / (lo * (hi / lo) ** frac))
        self.w = torch.nn.ParameterList()
        self.b = torch.nn.ParameterList()
        for l in range(self.depth + 1):
            self.w.append(torch.nn.Parameter(tensors[f"layers.{l}.weight"].clone()))
            self.b.append(torch.nn.Parameter(tensors[f"layers.{l}.bias"].clone()))
        self.lora_a = None
        self.scale = 0.0

    def add_lora(self, rank, alpha, gen):
        self.lora_a = torch.nn.ParameterList()
        self.lora_b = torch.nn.ParameterList()
        for w in self.w:
            fan_in = w.shape[0]
            self.lora_a.append(torch.nn.Parameter(torch.randn(fan_in, rank, generator=gen) / math.sqrt(fan_in)))
            self.lora_b.append(torch.nn.Parameter(torch.zeros(rank, w.shape[1])))  # B = 0: starts at the base
        self.scale = alpha / rank
        for p in list(self.w) + list(self.b):
            p.requires_grad_(False)

    def embed(self, tau):
        ang = 2.0 * math.pi * tau[:, None] * self.inv_period[None, :]
        return torch.cat([torch.sin(ang), torch.cos(ang)], dim=1)

    def velocity(self, obs, x, tau):
        """obs [B, O], x [B, H*D], tau [B] -> v [B, H*D]."""
        z = torch.cat([obs, self.embed(tau), x], dim=1)
        for l in range(self.depth + 1):
            p = z @ self.w[l] + self.b[l]
            if self.lora_a is not None:
                p = p + self.scale * ((z @ self.lora_a[l]) @ self.lora_b[l])
            z = torch.nn.functional.silu(p) if l < self.depth else p
        return z

    def first_actions(self, obs, noise):
        """10-step Euler from noise [B, H, D] at tau = 1 to 0; returns a_0 [B, D]."""
        x = noise.reshape(noise.shape[0], -1)
        dt = -1.0 / self.steps
        for s in range(self.steps):
            tau = torch.full((x.shape[0],), 1.0 + s * dt)
            x = x + dt * self.velocity(obs, x, tau)
        return x.reshape(noise.shape)[:, 0, :]

    def folded(self):
        """Base weights with the adapter merged (W + s*A*B), in the C++ file layout."""
        out = {}
        for l in range(self.depth + 1):
            w = self.w[l].detach().clone()
            if self.lora_a is not None:
                w = w + self.scale * (self.lora_a[l].detach() @ self.lora_b[l].detach())
            out[f"layers.{l}.weight"] = w
            out[f"layers.{l}.bias"] = self.b[l].detach().clone()
        return out


# ---- the library's Rng and positive-anchored sampler (core/rng.hpp, bank/batch_sampler.hpp) -------
M64 = (1 << 64) - 1


def _splitmix64(z):
    z = (z + 0x9E3779B97F4A7C15) & M64
    r = z
    r = ((r ^ (r >> 30)) * 0xBF58476D1CE4E5B9) & M64
    r = ((r ^ (r >> 27)) * 0x94D049BB133111EB) & M64
    return z, r ^ (r >> 31)


def _rotl(x, k):
    return ((x << k) | (x >> (64 - k))) & M64


class LibraryRng:
    """failbank::Rng: xoshiro256** seeded through splitmix64 (only what the sampler draws)."""

    def __init__(self, seed):
        z, self.s = seed & M64, []
        for _ in range(4):
            z, r = _splitmix64(z)
            self.s.append(r)

    def fork(self, stream):
        z = self.s[0] ^ ((stream * 0x9E3779B97F4A7C15) & M64) ^ self.s[3]
        return LibraryRng(_splitmix64(z)[1])

    def next(self):
        s = self.s
        result = (_rotl((s[1] * 5) & M64, 7) * 9) & M64
        t = (s[1] << 17) & M64
        s[2] ^= s[0]
        s[3] ^= s[1]
        s[1] ^= s[2]
        s[0] ^= s[3]
        s[2] ^= t
        s[3] = _rotl(s[3], 45)
        return result

    def uniform_index(self, n):
        limit = M64 - M64 % n
        while True:
            r = self.next()
            if r < limit:
                return r % n

    def state(self):
        return list(self.s)

    def set_state(self, st):
        self.s = list(st)


def _shuffle(v, rng):
    for i in range(len(v), 1, -1):
        j = rng.uniform_index(i)
        v[i - 1], v[j] = v[j], v[i - 1]


class PositiveAnchoredSampler:
    """bank::PositiveAnchoredSampler: every batch holds at least one positive-weight row."""

    def __init__(self, weights, batch_size, replay_epochs=False):
        w = [float(x) for x in weights]
        if batch_size < 1 or not w:
            raise ValueError("PositiveAnchoredSampler: needs batch size >= 1 and a non-empty bank")
        for i, x in enumerate(w):
            if not math.isfinite(x) or x < 0:
                raise ValueError(f"PositiveAnchoredSampler: record {i}: weight must be finite and >= 0, got {x}")
        self.n, self.b, self.replay = len(w), batch_size, replay_epochs
        self.positives = [i for i, x in enumerate(w) if x > 0]
        if not self.positives:
            raise ValueError(f"PositiveAnchoredSampler: the bank has zero positive weight ({self.n} records)")
        self.per_epoch = (self.n + self.b - 1) // self.b
        self.batch, self.epoch, self.epoch0 = 0, 0, None
        self.fill, self.fill_pos = [], 0

    def _start_epoch(self, rng):
        if self.replay:
            if self.epoch0 is None:
                self.epoch0 = rng.state()
            else:
                rng.set_state(self.epoch0)
        self.pos_perm = list(self.positives)
        _shuffle(self.pos_perm, rng)
        self.fill = list(range(self.n))
        _shuffle(self.fill, rng)
        self.fill_pos = 0

    def next(self, rng):
        if self.batch == 0:
            self._start_epoch(rng)
        out = [self.pos_perm[self.batch % len(self.pos_perm)]]
        for _ in range(1, self.b):
            if self.fill_pos == len(self.fill):
                self.fill = list(range(self.n))
                _shuffle(self.fill, rng)
                self.fill_pos = 0
            out.append(self.fill[self.fill_pos])
            self.fill_pos += 1
        _shuffle(out, rng)
        self.batch += 1
        if self.batch == self.per_epoch:
            self.batch, self.epoch = 0, self.epoch + 1
        return out


def per_step_losses(policy, obs, actions, eps, tau):
    """l[b,h] = mean over all D dims of (v - u)^2 (openpi counts the padded dims)."""
    b, h, d = actions.shape
    a = actions.reshape(b, -1)
    e = eps.reshape(b, -1)
    xt = tau[:, None] * e + (1.0 - tau[:, None]) * a
    v = policy.velocity(obs, xt, tau)
    return ((v - (e - a)) ** 2).reshape(b, h, d).mean(dim=2)


def weighted_loss(losses, w, k, den):
    k = min(k, losses.shape[1])
    m = (w > 0).to(losses.dtype)
    return (w[:, None] * m[:, None] * losses[:, :k]).sum() / den


def lr_at(step, peak=3e-5, end=3e-6, warmup=20, decay=400):
    init = peak / (warmup + 1)
    if step < warmup:
        return init + (peak - init) * step / warmup
    c = decay - warmup
    if c <= 0:
        return end
    s = min(step - warmup, c)
    cos = 0.5 * (1.0 + math.cos(math.pi * s / c))
    return peak * ((1.0 - end / peak) * cos + end / peak)


class Export:
    def __init__(self, d, obs_key):
        self.index = json.load(open(os.path.join(d, "index.json")))
        self.t, _ = read_safetensors(os.path.join(d, "export.safetensors"))
        self.obs_key = obs_key
        self.k = int(self.index["loss"]["supervise_first_k"])
        self.normaliser = self.index["loss"]["normaliser"]
        self.H = int(self.index["horizon"])
        self.mass = float(self.t["train/weight"].sum())
        self.N = int(self.t["train/weight"].shape[0])

    def obs(self, split):
        o = self.t[f"{split}/obs/{self.obs_key}"]
        return o.reshape(o.shape[0], -1)

    def den(self, w_batch, normaliser):
        steps = min(self.k, self.H)
        if normaliser == "bank":
            return max(1.0, self.mass * steps) * w_batch.shape[0] / self.N
        return max(1.0, float((w_batch * (w_batch > 0)).sum()) * steps)

    def heldout_outputs(self, policy):
        with torch.no_grad():
            o = self.obs("heldout")
            l = per_step_losses(policy, o, self.t["heldout/target"], self.t["heldout/loss_noise"], self.t["heldout/tau"])
            a0 = policy.first_actions(o, self.t["heldout/sampling_noise"])
        return {"flow_loss": l, "first_actions": a0}


def cmd_parity(args):
    ex = Export(args.export, args.obs_key)
    tensors, meta = read_safetensors(args.policy)
    pol = FlowMlp(tensors, meta)
    w = ex.t["heldout/weight"]
    losses = per_step_losses(pol, ex.obs("heldout"), ex.t["heldout/target"], ex.t["heldout/loss_noise"], ex.t["heldout/tau"])
    loss = weighted_loss(losses, w, ex.k, ex.den(w, args.normaliser or ex.normaliser))
    loss.backward()
    g = torch.sqrt(sum((p.grad ** 2).sum() for p in pol.parameters() if p.grad is not None))
    json.dump({"loss": float(loss), "grad_norm": float(g)}, open(args.out, "w"))


def cmd_batches(args):
    ex = Export(args.export, args.obs_key)
    sampler = PositiveAnchoredSampler(ex.t["train/weight"].tolist(), args.batch, args.replay_epochs)
    rng = LibraryRng(args.seed).fork(2)
    json.dump({"batches": [sampler.next(rng) for _ in range(args.count)]}, open(args.out, "w"))


def guard_view(ex, policy):
    """The guard's view on V (update::evaluate_on_heldout): weighted first-k loss with V as its own
    batch, full-chunk mean flow loss, and the outputs `failbank guard` reads."""
    out = ex.heldout_outputs(policy)
    w = ex.t["heldout/weight"]
    out["triggered_loss"] = float(weighted_loss(out["flow_loss"], w, ex.k, ex.den(w, "batch")))
    out["mean_flow_loss"] = float(out["flow_loss"].mean())
    return out


def compare_point(cand, ref, step, ratio_limit, drift_limit):
    """update::compare_to_reference (paper Eq. 6)."""
    tiny = float(np.finfo(np.float32).tiny)
    ratio = cand["mean_flow_loss"] / max(ref["mean_flow_loss"], tiny)
    drift = float((cand["first_actions"] - ref["first_actions"]).abs().mean())
    finite = all(math.isfinite(x) for x in (cand["triggered_loss"], ratio, drift))
    return {"step": step, "triggered_loss": cand["triggered_loss"], "quiet_flow_loss": cand["mean_flow_loss"],
            "quiet_flow_ratio": ratio, "quiet_drift": drift,
            "accepted": finite and ratio <= ratio_limit and drift <= drift_limit, "improved": False}


def cmd_train(args):
    ex = Export(args.export, args.obs_key)
    tensors, meta = read_safetensors(args.policy)
    gen = torch.Generator().manual_seed(args.seed)
    ref = FlowMlp(tensors, meta)
    pol = FlowMlp(tensors, meta)
    pol.add_lora(args.rank, args.alpha, gen)
    params = [p for p in pol.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=args.peak_lr, betas=(0.9, 0.95), eps=1e-8, weight_decay=1e-10)
    beta = torch.distributions.Beta(torch.tensor(1.5), torch.tensor(1.0))
    torch.manual_seed(args.seed)  # Beta.sample draws tau from torch's global generator
    obs, target, w = ex.obs("train"), ex.t["train/target"], ex.t["train/weight"]
    normaliser = args.normaliser or ex.normaliser
    sampler = PositiveAnchoredSampler(w.tolist(), args.batch, args.replay_epochs)
    data_rng = LibraryRng(args.seed).fork(2)  # update::update's batch-order stream
    reference = guard_view(ex, ref)
    points, best, best_params, non_improving, stopped_early = [], math.inf, None, 0, False
    log = []
    for step in range(args.steps):
        idx = torch.tensor(sampler.next(data_rng), dtype=torch.long)
        eps = torch.randn(target[idx].shape, generator=gen)
        tau = 0.999 * beta.sample((args.batch,)) + 0.001
        losses = per_step_losses(pol, obs[idx], target[idx], eps, tau)
        loss = weighted_loss(losses, w[idx], ex.k, ex.den(w[idx], normaliser))
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        for g in opt.param_groups:
            g["lr"] = lr_at(step, peak=args.peak_lr, end=args.peak_lr / 10)
        opt.step()
        log.append(float(loss))
        done = step + 1
        if done == args.steps or (args.validation_interval > 0 and done % args.validation_interval == 0):
            point = compare_point(guard_view(ex, pol), reference, done, args.flow_ratio_limit, args.drift_limit)
            point["improved"] = point["accepted"] and point["triggered_loss"] < best
            if point["improved"]:
                best, non_improving = point["triggered_loss"], 0
                best_params = [p.detach().clone() for p in params]
            else:
                non_improving += 1
            points.append(point)
            if done < args.steps and non_improving >= args.patience:
                stopped_early = True
                break
    accepted = best_params is not None
    if accepted:  # back to the best accepted point, as update::update does
        with torch.no_grad():
            for p, b in zip(params, best_params):
                p.copy_(b)
    os.makedirs(args.out, exist_ok=True)
    keep = ("flow_loss", "first_actions")
    write_safetensors(os.path.join(args.out, "candidate_outputs.safetensors"),
                      {k: v for k, v in ex.heldout_outputs(pol).items() if k in keep})
    write_safetensors(os.path.join(args.out, "reference_outputs.safetensors"), {k: reference[k] for k in keep})
    write_safetensors(os.path.join(args.out, "candidate_policy.safetensors"), pol.folded(), pol.meta)
    best_point = next((p for p in points if p["improved"] and p["triggered_loss"] == best), None)
    json.dump({"train_loss": log, "steps": args.steps, "steps_run": len(log), "rank": args.rank, "alpha": args.alpha,
               "validation_interval": args.validation_interval, "patience": args.patience,
               "validation_points": points, "accepted": accepted, "stopped_early": stopped_early,
               "best_step": best_point["step"] if best_point else None,
               "quiet_flow_loss_ratio_limit": args.flow_ratio_limit, "quiet_action_drift_limit": args.drift_limit},
              open(os.path.join(args.out, "train_log.json"), "w"), indent=1)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    for name in ("train", "parity", "batches"):
        s = sub.add_parser(name)
        s.add_argument("export")
        if name != "batches":
            s.add_argument("--policy", required=True)
        s.add_argument("--out", required=True)
        s.add_argument("--obs-key", default="observation/state")
        s.add_argument("--normaliser", choices=["bank", "batch"], default=None, help="default: the export's")
        if name in ("train", "batches"):
            s.add_argument("--batch", type=int, default=32)
            s.add_argument("--seed", type=int, default=0)
            s.add_argument("--replay-epochs", action="store_true", help="the release's epoch-replay quirk")
        if name == "batches":
            s.add_argument("--count", type=int, default=25)
        if name == "train":
            s.add_argument("--steps", type=int, default=800)
            s.add_argument("--rank", type=int, default=32)
            s.add_argument("--alpha", type=float, default=32.0)
            s.add_argument("--peak-lr", type=float, default=3e-5)
            s.add_argument("--validation-interval", type=int, default=0, help="0: validate at the last step only")
            s.add_argument("--patience", type=int, default=99)
            s.add_argument("--flow-ratio-limit", type=float, default=1.10, help="paper App. E.7")
            s.add_argument("--drift-limit", type=float, default=0.05, help="paper App. E.7")
    args = p.parse_args()
    {"train": cmd_train, "parity": cmd_parity, "batches": cmd_batches}[args.cmd](args)


if __name__ == "__main__":
    sys.exit(main())
