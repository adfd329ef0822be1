#!/usr/bin/python3
"""A test policy server that follows openpi's websocket policy-server protocol.

Built on Debian 12's python3-websockets (10.4 API: websockets.serve, process_request(path,
headers)) and python3-msgpack, written from the protocol description (one binary msgpack
metadata frame after the upgrade; binary msgpack obs -> binary msgpack result with `actions` and
`server_timing`; on an exception a text frame with the traceback and close 1011; GET /healthz ->
200 "OK\\n"; ndarrays as {__ndarray__, data, dtype, shape} maps with bin keys).

The policy is deterministic: actions[h, j] = sum_i W[h, j, i] * state[i] + B[h, j] in float64 with
W, B fixed by formula (see linear_policy; W times --scale), summed over i in index order so a C++
mirror gives the same bits, returned as --actions-dtype. With `echo` in the
observation the reply also carries every received ndarray re-encoded (`echo/<key>`), the
sha256 of its dtype/shape/bytes (`digest/<key>`), and fixed server-made arrays (`made/<dtype>`).

Faults (for the client's tests): --die-after N exits the process on request N (1-based) before
replying; --fault KIND on request --fault-at N sends a malformed frame, a wrong-shape or
wrong-dtype chunk, or raises (error frame + 1011); --delay-ms sleeps before each reply (only
request --delay-at N when given). --ping-interval/--ping-timeout set the websockets keepalive; during
a delay the handler also pings the client every --ping-interval itself and fails the request (error
frame + 1011) when a pong does not come within --ping-timeout; the reply's server_timing.pongs
counts the pongs it got.
Prints "PORT <n>" on stdout once listening (--port 0 lets the OS pick a free one).
"""
import argparse
import asyncio
import hashlib
import http
import os
import sys
import time
import traceback

import msgpack
import numpy as np
import websockets


def encode_default(obj):
    if isinstance(obj, np.ndarray):
        return {b"__ndarray__": True, b"data": obj.tobytes(), b"dtype": obj.dtype.str, b"shape": list(obj.shape)}
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    return obj


def decode_hook(obj):
    if b"__ndarray__" in obj:
        dt = np.dtype(obj[b"dtype"])
        if dt.kind not in "biuf":
            raise ValueError(f"refusing dtype {dt.str}")
        return np.ndarray(buffer=obj[b"data"], dtype=dt, shape=tuple(obj[b"shape"]))
    if b"__npgeneric__" in obj:
        return np.dtype(obj[b"dtype"]).type(obj[b"data"])
    return obj


def pack(x):
    return msgpack.packb(x, default=encode_default, use_bin_type=True)


def unpack(b):
    return msgpack.unpackb(b, object_hook=decode_hook, raw=False)


def linear_policy(state, horizon, dim=7, scale=1.0):
    """W[h, j, i] = scale * (((h + 1) * (j + 2) + 3 * i) % 11 - 5) / 50, B[h, j] = (h - j) / 100."""
    state = np.asarray(state, dtype=np.float64).reshape(-1)
    n = state.shape[0]
    h, j, i = np.meshgrid(np.arange(horizon), np.arange(dim), np.arange(n), indexing="ij")
    w = scale * (((((h + 1) * (j + 2) + 3 * i) % 11) - 5) / 50.0)
    b = (np.arange(horizon)[:, None] - np.arange(dim)[None, :]) / 100.0
    acc = np.zeros((horizon, dim))
    for k in range(n):  # index order, no pairwise summation: reproducible elsewhere
        acc = acc + w[:, :, k] * state[k]
    return acc + b


MADE_DTYPES = ["|u1", "|i1", "<i2", "<u2", "<i4", "<i8", "<f4", "<f8", ">f4", ">i4", "|b1"]


def made_arrays():
    out = {}
    for d in MADE_DTYPES:
        dt = np.dtype(d)
        if dt.kind == "b":
            out[d] = (np.arange(24) % 3 == 0).reshape(2, 3, 4)
        elif dt.kind == "f":
            out[d] = ((np.arange(24) - 7.25) / 3.0).astype(dt).reshape(2, 3, 4)
        else:
            out[d] = (np.arange(24) - (7 if dt.kind == "i" else 0)).astype(dt).reshape(2, 3, 4)
    return out


def digest(a):
    return hashlib.sha256(a.dtype.str.encode() + repr(tuple(int(s) for s in a.shape)).encode() + a.tobytes()).hexdigest()


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=0)
    p.add_argument("--horizon", type=int, default=10)
    p.add_argument("--actions-dtype", default="<f4")
    p.add_argument("--state-key", default="observation/state")
    p.add_argument("--die-after", type=int, default=0)
    p.add_argument("--fault", choices=["malformed", "wrong-shape", "wrong-dtype", "error", "bad-bytes"], default=None)
    p.add_argument("--fault-at", type=int, default=1)
    p.add_argument("--delay-ms", type=float, default=0.0)
    p.add_argument("--delay-at", type=int, default=0, help="delay only this request (1-based); 0: every one")
    p.add_argument("--scale", type=float, default=1.0)
    p.add_argument("--ping-interval", type=float, default=20.0, help="websockets keepalive (its default 20 s)")
    p.add_argument("--ping-timeout", type=float, default=20.0)
    p.add_argument("--require-api-key", default=None)
    args = p.parse_args()

    requests = [0]  # over all connections: a fault hits the Nth request the process serves
    metadata = {"policy": "linear", "action_horizon": args.horizon, "action_dim": 7,
                "fixed": np.array([1.5, -2.0], dtype="<f4")}

    def process_request(path, headers):
        if path == "/healthz":
            return http.HTTPStatus.OK, [], b"OK\n"
        if args.require_api_key is not None and headers.get("Authorization") != "Api-Key " + args.require_api_key:
            return http.HTTPStatus.UNAUTHORIZED, [], b"bad api key\n"
        return None

    async def handler(ws, path=None):
        await ws.send(pack(metadata))
        prev_total = None
        while True:
            t0 = time.monotonic()
            try:
                msg = await ws.recv()
            except websockets.ConnectionClosed:
                return
            try:
                if isinstance(msg, str):
                    raise TypeError("expected a binary frame, got text")
                requests[0] += 1
                n = requests[0]
                if args.die_after and n >= args.die_after:
                    os._exit(3)
                obs = unpack(msg)
                t1 = time.monotonic()
                pongs = 0
                if args.delay_ms > 0 and (args.delay_at == 0 or n == args.delay_at):
                    end = time.monotonic() + args.delay_ms / 1000.0
                    while time.monotonic() < end:  # a long step: the client must keep answering pings
                        waiter = await ws.ping()
                        try:
                            await asyncio.wait_for(waiter, args.ping_timeout)
                        except asyncio.TimeoutError:
                            raise RuntimeError(f"no pong within {args.ping_timeout} s during the delay of request {n}")
                        pongs += 1
                        await asyncio.sleep(max(0.0, min(args.ping_interval, end - time.monotonic())))
                fault = args.fault if n == args.fault_at else None
                if fault == "error":
                    raise RuntimeError(f"policy failed on request {n}")
                if fault == "malformed":
                    await ws.send(b"\xc1\x00not msgpack")
                    continue
                if fault == "bad-bytes":
                    await ws.send(pack({"actions": {b"__ndarray__": True, b"data": b"\x00" * 5, b"dtype": "<f4",
                                                    b"shape": [args.horizon, 7]}}))
                    continue
                state = obs.get(args.state_key, np.zeros(8))
                actions = linear_policy(state, args.horizon, scale=args.scale)
                if fault == "wrong-shape":
                    actions = actions[:, :6]
                out = {"actions": actions.astype(np.complex64 if fault == "wrong-dtype" else np.dtype(args.actions_dtype))}
                if "echo" in obs:
                    for k, v in obs.items():
                        if isinstance(v, np.ndarray):
                            out["echo/" + k] = v
                            out["digest/" + k] = digest(v)
                        else:
                            out["echo/" + k] = v
                    out["made"] = made_arrays()
                out["server_timing"] = {"infer_ms": (time.monotonic() - t1) * 1000.0, "pongs": pongs}
                if prev_total is not None:
                    out["server_timing"]["prev_total_ms"] = prev_total * 1000.0
                await ws.send(pack(out))
                prev_total = time.monotonic() - t0
            except Exception:
                await ws.send(traceback.format_exc())
                await ws.close(code=1011, reason="Internal server error. Traceback included in previous frame.")
                return

    async def run():
        async with websockets.serve(handler, args.host, args.port, process_request=process_request,
                                    compression=None, max_size=None, ping_interval=args.ping_interval,
                                    ping_timeout=args.ping_timeout) as server:
            port = server.sockets[0].getsockname()[1]
            print(f"PORT {port}", flush=True)
            await asyncio.Future()

    try:
        asyncio.run(run())
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    sys.exit(main())
