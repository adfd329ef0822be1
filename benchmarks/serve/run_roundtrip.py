#!/usr/bin/python3
"""Side-by-side round-trip overhead of one openpi inference on localhost.

Starts tests/serve/openpi_server.py (openpi's protocol on Debian's python3-websockets 10.4 and
python3-msgpack), then, alternating for --rounds rounds, times
  cpp: benchmarks/serve/bench_openpi_roundtrip (failbank::serve::OpenpiClient), and
  py:  openpi's Python client protocol (websocket_client_policy + msgpack_numpy: pack the obs
       dict with the __ndarray__ encoding, send, recv, unpack) with the same Python libraries,
on the same observation: two uint8 224x224x3 images, a float32 state (8), a prompt. Overhead is
the round trip minus the server's own server_timing.infer_ms. Prints medians per round and
overall.
  run_roundtrip.py --bench build/benchmarks/serve/bench_openpi_roundtrip [--n 300] [--rounds 3]
"""
import argparse
import asyncio
import os
import platform
import statistics
import subprocess
import sys
import time

import msgpack
import numpy as np
import websockets

HERE = os.path.dirname(os.path.abspath(__file__))
SERVER = os.path.join(HERE, "..", "..", "tests", "serve", "openpi_server.py")


def pack_default(obj):
    if isinstance(obj, np.ndarray):
        return {b"__ndarray__": True, b"data": obj.tobytes(), b"dtype": obj.dtype.str, b"shape": obj.shape}
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    return obj


def unpack_hook(obj):
    if b"__ndarray__" in obj:
        return np.ndarray(buffer=obj[b"data"], dtype=np.dtype(obj[b"dtype"]), shape=obj[b"shape"])
    if b"__npgeneric__" in obj:
        return np.dtype(obj[b"dtype"]).type(obj[b"data"])
    return obj


async def py_client(port, n, warmup):
    img = (np.arange(224 * 224 * 3, dtype=np.uint64) * 31 % 256).astype(np.uint8).reshape(224, 224, 3)
    state = np.array([0.1, -0.2, 0.3, 0.0, 0.5, -0.1, 0.02, -0.02], dtype=np.float32)
    packer = msgpack.Packer(default=pack_default)
    total, overhead = [], []
    async with websockets.connect(f"ws://127.0.0.1:{port}", compression=None, max_size=None) as ws:
        msgpack.unpackb(await ws.recv(), object_hook=unpack_hook)  # metadata
        for i in range(warmup + n):
            t0 = time.perf_counter()
            obs = {"observation/image": img, "observation/wrist_image": img, "observation/state": state,
                   "prompt": "put the mango in the bowl"}
            await ws.send(packer.pack(obs))
            r = msgpack.unpackb(await ws.recv(), object_hook=unpack_hook)
            ms = (time.perf_counter() - t0) * 1000.0
            assert r["actions"].ndim == 2
            if i >= warmup:
                total.append(ms)
                overhead.append(ms - r["server_timing"]["infer_ms"])
    return total, overhead


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--bench", required=True)
    p.add_argument("--n", type=int, default=300)
    p.add_argument("--warmup", type=int, default=20)
    p.add_argument("--rounds", type=int, default=3)
    a = p.parse_args()
    srv = subprocess.Popen(["/usr/bin/python3", SERVER, "--port", "0"], stdout=subprocess.PIPE, text=True)
    try:
        port = int(srv.stdout.readline().split()[1])
        print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, {platform.platform()}")
        print(f"server: tests/serve/openpi_server.py on 127.0.0.1:{port}; obs 2x uint8 224x224x3 + f4(8) + prompt")
        cpp_med, py_med = [], []
        for r in range(a.rounds):
            out = subprocess.run([a.bench, "--port", str(port), "--n", str(a.n), "--warmup", str(a.warmup)],
                                 check=True, capture_output=True, text=True).stdout.strip()
            print(f"round {r}: {out}")
            cpp_med.append(float(out.split("overhead median ")[1].split()[0]))
            total, over = asyncio.run(py_client(port, a.n, a.warmup))
            q = statistics.quantiles(over, n=10)
            print(f"round {r}: py    n={a.n}  round trip median {statistics.median(total):.3f} ms  "
                  f"overhead median {statistics.median(over):.3f} ms (p10 {q[0]:.3f}, p90 {q[-1]:.3f})")
            py_med.append(statistics.median(over))
        print(f"overall: overhead median of round medians: cpp {statistics.median(cpp_med):.3f} ms, "
              f"py {statistics.median(py_med):.3f} ms")
    finally:
        srv.terminate()
        srv.wait()


if __name__ == "__main__":
    sys.exit(main())
