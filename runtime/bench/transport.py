"""`cogact-bench runtime`, transport part: one policy request over each transport the project offers, against
openpi's websocket + msgpack as the baseline, in one run.

Same payload everywhere: one H x W x 3 uint8 image and the instruction in, a 16 x 7 float32 chunk out, from a
zero-time model (ConstantPolicy), at 224 x 224 and 480 x 640. The server is one process; every client is a process
of its own (the openpi one runs the real `openpi-client` in .venv-openpi: runtime/bench/openpi_runner.py), so a
client's CPU per request is its process's CPU time over its requests. Requests go in interleaved blocks: block b
of every transport runs before block b + 1 of any, in an order that rotates, so load changes hit all alike.

Rows:
    stream              the project's stream transport (cogact-serve --stream-listen; policy/transport/stream_*.py)
    zenoh               the project's zenoh transport as configured (shared memory off: runtime/zenoh_session.py)
    zenoh shm           the same with zenoh's shared-memory transport on (what one host could use)
    openpi (baseline)   openpi-client -> a server written as openpi's WebsocketPolicyServer is (asyncio websockets,
                        compression off, msgpack-numpy in and out, the policy called in the handler)
    openpi -> cogact    openpi-client -> cogact-serve --openpi-listen (the project's openpi front end)
Each row: median and p99 round trip (ms), requests/s (requests over the blocks' wall time), client CPU per request
(ms), and against the baseline: median and p99 ratios (below 1: faster), requests/s ratio (above 1: more).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from runtime import child_process
from runtime.bench.runtime_suite import ConstantPolicy  # the zero-time model both transport benches serve
from runtime.contracts import Observation

ROOT = Path(__file__).resolve().parents[2]
OPENPI_PYTHON = ROOT / ".venv-openpi" / "bin" / "python"
OPENPI_CLIENT = Path(__file__).resolve().parent / "openpi_runner.py"
INSTRUCTION = "put the red block on the blue plate"
BASELINE = "openpi (baseline)"
SIZES = ((224, 224), (480, 640))
SHM_FOLDER = "/dev/shm"


@dataclass(frozen=True)
class TransportRow:
    size: tuple[int, int]
    name: str
    median_ms: float
    p99_ms: float
    requests_per_s: float
    client_cpu_ms: float
    n: int


# ------------------------------------------------------------------------------------------------- server side
def zenoh_config(listen: list[str], connect: list[str], shm: bool):
    """The project's session config, with zenoh's shared-memory transport on or (as the project runs) off."""
    from runtime.zenoh_session import session_config  # zenoh: loaded once the command line is read

    conf = session_config(listen=listen, connect=connect)
    conf.insert_json5("transport/shared_memory/enabled", "true" if shm else "false")
    return conf


def serve_openpi_baseline(port: int, chunk: np.ndarray, ready: threading.Event) -> None:
    """openpi's server loop (WebsocketPolicyServer): metadata on connect, then unpack -> infer -> pack, per message."""
    from websockets.asyncio.server import serve

    from policy.transport.openpi_msgpack import packb, unpackb  # msgpack and zenoh: only in the server process

    async def handler(ws) -> None:
        await ws.send(packb({"model": "openpi-baseline"}))
        while True:
            try:
                obs = unpackb(await ws.recv())
            except Exception:  # the client went away
                return
            t0 = time.monotonic()
            if obs["observation/image"].ndim != 3:
                raise ValueError("bad image")
            reply = {"actions": chunk, "server_timing": {"infer_ms": (time.monotonic() - t0) * 1e3}}
            await ws.send(packb(reply))

    async def main() -> None:
        async with serve(handler, "127.0.0.1", port, compression=None, max_size=None):
            ready.set()
            await asyncio.Future()

    asyncio.run(main())


def serve(ports: dict[str, int]) -> int:
    """The server process: every transport at once around one ConstantPolicy."""
    import zenoh

    from policy.transport.openpi_server import OpenpiServer  # zenoh, msgpack, websockets: only in the server process
    from policy.transport.server import PolicyServer  # zenoh: likewise
    from policy.transport.stream_server import StreamPolicyServer  # zenoh (the policy.transport package): likewise

    policy = ConstantPolicy()
    plain = zenoh.open(zenoh_config([f"tcp/127.0.0.1:{ports['zenoh']}"], [], shm=False))
    shm = zenoh.open(zenoh_config([f"tcp/127.0.0.1:{ports['zenoh_shm']}"], [], shm=True))
    server = PolicyServer(policy, plain, prefix="bench")
    server_shm = PolicyServer(policy, shm, prefix="bench")
    stream = StreamPolicyServer(server.serve_request, server.meta, "127.0.0.1", ports["stream"],
                                model_id=policy.model_id)
    front = OpenpiServer(server, "127.0.0.1", ports["openpi_cogact"])
    ready = threading.Event()
    threading.Thread(target=serve_openpi_baseline, args=(ports["openpi"], policy.chunk, ready), daemon=True).start()
    ready.wait(10)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    print("READY", flush=True)
    stop.wait()
    front.close()
    stream.close()
    server.close()
    server_shm.close()
    plain.close()
    shm.close()
    return 0


# ------------------------------------------------------------------------------------------------- client side
def run_client(kind: str, port: int, height: int, width: int) -> int:
    """A project client process in the runner protocol (see runtime/bench/openpi_runner.py)."""
    import zenoh

    from policy.transport.client import ZenohPolicyClient  # zenoh: only in a client process
    from policy.transport.stream_client import StreamPolicyClient  # zenoh (the policy.transport package): likewise
    from runtime.policy_probe import wait_for_policy  # zenoh (the policy.transport package): likewise

    image = np.random.default_rng(0).integers(0, 256, (height, width, 3), dtype=np.uint8)
    if kind == "stream":
        client = StreamPolicyClient(f"stream/127.0.0.1:{port}", timeout=5.0)
    else:
        session = zenoh.open(zenoh_config([], [f"tcp/127.0.0.1:{port}"], shm=(kind == "zenoh_shm")))
        client = ZenohPolicyClient(prefix="bench", timeout=5.0, session=session)
    wait_for_policy(client, f"127.0.0.1:{port}", 1.0, 20.0, lambda _msg: None)
    obs = Observation(image=image, t_obs=time.monotonic(), instruction=INSTRUCTION)
    client.infer(obs)
    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        if line.strip() == "quit":
            break
        lat = []
        cpu0, wall0 = time.process_time(), time.perf_counter()
        for _ in range(int(line)):
            t0 = time.perf_counter()
            chunk = client.infer(obs)
            lat.append((time.perf_counter() - t0) * 1e3)
            if chunk.actions.shape != (16, 7):
                raise RuntimeError("bench round trip failed")
        print(json.dumps({"lat_ms": lat, "cpu_s": time.process_time() - cpu0, "wall_s": time.perf_counter() - wall0}),
              flush=True)
    client.close()
    return 0


class Runner:
    """One client process, driven block by block over its stdin / stdout."""

    def __init__(self, name: str, cmd: list[str]) -> None:
        self.name = name
        self.proc = child_process.spawn(cmd, cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                        env=dict(os.environ, PYTHONUNBUFFERED="1"))
        line = self.proc.stdout.readline()
        if not line.startswith("{"):
            self.close()
            raise RuntimeError(f"{name} client did not start: {line!r}")
        self.lat: list[float] = []
        self.cpu_s = self.wall_s = 0.0

    def block(self, n: int, keep: bool) -> None:
        self.proc.stdin.write(f"{n}\n")
        self.proc.stdin.flush()
        out = json.loads(self.proc.stdout.readline())
        if keep:
            self.lat += out["lat_ms"]
            self.cpu_s += out["cpu_s"]
            self.wall_s += out["wall_s"]

    def row(self, size: tuple[int, int]) -> TransportRow:
        a = np.asarray(self.lat)
        return TransportRow(size, self.name, float(np.median(a)), float(np.percentile(a, 99)),
                            len(a) / self.wall_s, self.cpu_s / len(a) * 1e3, len(a))

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.write("quit\n")
                self.proc.stdin.flush()
            except OSError:
                pass
        child_process.stop(self.proc, 5.0)


def compare_transports(blocks: int, per_block: int, warmup: int, sizes=SIZES) -> list[TransportRow]:
    """Start the server and every client, run interleaved blocks at each size, return one row per transport."""
    from runtime.zenoh_session import free_tcp_port  # zenoh: loaded once the command line is read

    if not OPENPI_PYTHON.is_file():
        raise RuntimeError(f"{OPENPI_PYTHON} not found: scripts/setup.sh makes the openpi-client environment")
    ports = {k: free_tcp_port() for k in ("zenoh", "zenoh_shm", "stream", "openpi", "openpi_cogact")}
    segments_before = shm_segments()
    server = child_process.spawn([sys.executable, "-m", "runtime.bench.transport", "--serve", json.dumps(ports)],
                                 cwd=ROOT, stdout=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    rows: list[TransportRow] = []
    try:
        if "READY" not in server.stdout.readline():
            raise RuntimeError("bench server did not start")
        for height, width in sizes:
            def project(kind: str) -> list[str]:
                return [sys.executable, "-m", "runtime.bench.transport", "--client", kind, "--port",
                        str(ports[kind]), "--height", str(height), "--width", str(width)]

            def openpi(port: int) -> list[str]:
                return [str(OPENPI_PYTHON), str(OPENPI_CLIENT), "--port", str(port), "--height", str(height),
                        "--width", str(width)]

            specs = [("stream", project("stream")), ("zenoh", project("zenoh")), ("zenoh shm", project("zenoh_shm")),
                     (BASELINE, openpi(ports["openpi"])), ("openpi -> cogact", openpi(ports["openpi_cogact"]))]
            runners: list[Runner] = []
            try:
                for name, cmd in specs:
                    runners.append(Runner(name, cmd))
                for r in runners:
                    r.block(warmup, keep=False)
                for b in range(blocks):
                    order = runners[b % len(runners):] + runners[:b % len(runners)]
                    for r in order:
                        r.block(per_block, keep=True)
                rows += [r.row((height, width)) for r in runners]
            finally:
                for r in runners:
                    r.close()
    finally:
        child_process.stop(server, 10.0)
        remove_new_shm_segments(segments_before)
    return rows


def shm_segments(folder: str = SHM_FOLDER) -> set[str]:
    """The zenoh shared-memory segments in `folder` now (files named `<id>.zenoh`)."""
    try:
        return {f for f in os.listdir(folder) if f.endswith(".zenoh")}
    except FileNotFoundError:
        return set()


def remove_new_shm_segments(before: set[str], folder: str = SHM_FOLDER) -> list[str]:
    """Remove the zenoh segments that appeared since `before` was taken: the bench's shm-on sessions do not unlink
    theirs when their processes end, and the bench leaves nothing behind. Returns what it removed."""
    removed = []
    for name in sorted(shm_segments(folder) - before):
        try:
            os.unlink(os.path.join(folder, name))
            removed.append(name)
        except FileNotFoundError:
            pass
    return removed


def format_rows(rows: list[TransportRow]) -> list[str]:
    """The table, with each row's ratios to the baseline of its size."""
    lines = [f"{'image':<9} {'transport':<18} {'median ms':>9} {'p99 ms':>8} {'req/s':>7} {'cpu ms/req':>10}   "
             f"vs openpi: median  p99  req/s  cpu"]
    for size in dict.fromkeys(r.size for r in rows):
        base = next(r for r in rows if r.size == size and r.name == BASELINE)
        for r in (r for r in rows if r.size == size):
            ratios = "" if r is base else (f"x{r.median_ms / base.median_ms:.2f} x{r.p99_ms / base.p99_ms:.2f} "
                                           f"x{r.requests_per_s / base.requests_per_s:.2f} "
                                           f"x{r.client_cpu_ms / base.client_cpu_ms:.2f}")
            lines.append(f"{size[0]}x{size[1]:<5} {r.name:<18} {r.median_ms:9.3f} {r.p99_ms:8.3f} "
                         f"{r.requests_per_s:7.0f} {r.client_cpu_ms:10.3f}   {ratios}")
    return lines


def stream_verdict(rows: list[TransportRow]) -> list[str]:
    """Whether the stream transport is at least as fast as the baseline in median, p99, req/s and client CPU."""
    out = []
    for size in dict.fromkeys(r.size for r in rows):
        base = next(r for r in rows if r.size == size and r.name == BASELINE)
        s = next(r for r in rows if r.size == size and r.name == "stream")
        checks = {"median": s.median_ms <= base.median_ms, "p99": s.p99_ms <= base.p99_ms,
                  "req/s": s.requests_per_s >= base.requests_per_s, "client cpu": s.client_cpu_ms <= base.client_cpu_ms}
        failed = [k for k, ok in checks.items() if not ok]
        out.append(f"{size[0]}x{size[1]}: stream {'beats or equals' if not failed else 'LOSES to'} openpi"
                   + (f" in {', '.join(failed)}" if failed else " in median, p99, req/s and client CPU"))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m runtime.bench.transport")
    p.add_argument("--serve", metavar="PORTS_JSON")
    p.add_argument("--client", choices=("stream", "zenoh", "zenoh_shm"))
    p.add_argument("--port", type=int)
    p.add_argument("--height", type=int, default=224)
    p.add_argument("--width", type=int, default=224)
    p.add_argument("--blocks", type=int, default=6)
    p.add_argument("--per-block", type=int, default=100)
    p.add_argument("--warmup", type=int, default=50)
    args = p.parse_args(argv)
    if args.serve:
        return serve(json.loads(args.serve))
    if args.client:
        return run_client(args.client, args.port, args.height, args.width)
    rows = compare_transports(args.blocks, args.per_block, args.warmup)
    print("\n".join(format_rows(rows) + stream_verdict(rows)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
