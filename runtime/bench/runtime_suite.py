"""`cogact-bench runtime`: transport round trip of one policy request, against openpi's transport and a raw zenoh
ping baseline.

    cogact-bench runtime [--blocks B --per-block N | --no-compare] [--requests N] [--warmup W] [--size 224] [--jpeg Q]

First the project's transports (stream, zenoh with shared memory off and on) against openpi's websocket + msgpack
(the real openpi-client), at 224 x 224 and 480 x 640: runtime/bench/transport.py. Then, all on loopback with the
server in another process:
- policy: ZenohPolicyClient.infer() of one 224 x 224 RGB image (raw, or JPEG with --jpeg) to a PolicyServer whose
  policy returns a constant 16 x 7 chunk at once: encode, zenoh query, decode, policy call, encode, reply, decode.
  The model's own time is excluded by construction (it is `cogact-bench policy`'s job).
- baseline: a raw zenoh get / reply with payloads of exactly the same sizes, no codec, in the same run.
Requests alternate between the two so machine load hits both alike. Prints median and p99 (ms) of each, the
ratio and the difference, and whether the policy path's p99 meets the 2 ms target.

End-to-end latency (observation -> command) and control deadline misses are added by the runtime's owner through
`END_TO_END_HOOKS` (see below); this module only owns the transport part.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from runtime import child_process
from runtime.bench.end_to_end import add_arguments, end_to_end_rows
from runtime.contracts import Observation

TARGET_P99_MS = 2.0
PING_KEY = "bench/ping"


@dataclass(frozen=True)
class Row:
    name: str
    median_ms: float
    p99_ms: float
    n: int
    note: str = ""


# ---------------------------------------------------------------------------------------------------------------
# HOOK for the end-to-end part (lead): append callables that take the parsed args and return Rows, e.g. camera
# frame -> chunk -> first command latency and loop deadline misses. They run after the transport rows.
END_TO_END_HOOKS: list[Callable[[argparse.Namespace], list[Row]]] = []
# ---------------------------------------------------------------------------------------------------------------


def _percentile(xs: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(xs), q))


class ConstantPolicy:
    """Returns one fixed chunk at once: isolates the transport from the model."""

    model_id = "bench-constant"
    action_frame = "base"
    unnorm_keys = ("bench",)

    def __init__(self) -> None:
        self.chunk = (np.arange(112, dtype=np.float32).reshape(16, 7) * 1e-3)

    def predict(self, image, instruction, unnorm_key=None):
        return self.chunk, None


def serve(listen: str, prefix: str, reply_size: int) -> int:
    """The server process: PolicyServer(ConstantPolicy) plus a raw ping queryable answering reply_size bytes."""
    from policy.transport.server import PolicyServer  # zenoh: loaded once the command line is read
    from runtime.zenoh_session import open_session  # zenoh: likewise

    session = open_session(listen=[listen])
    pong = bytes(reply_size)
    ping = session.declare_queryable(PING_KEY, lambda q: q.reply(PING_KEY, pong))
    server = PolicyServer(ConstantPolicy(), session, prefix=prefix)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    print("READY", flush=True)
    stop.wait()
    server.close()
    ping.undeclare()
    session.close()
    return 0


def _reply_size() -> int:
    from policy.transport.wire import Status, encode_reply  # zenoh (the policy.transport package): likewise

    return len(encode_reply(1, Status.OK, 0, 0, 0, 0, ConstantPolicy.model_id, ConstantPolicy().chunk))


def transport_rows(args: argparse.Namespace) -> list[Row]:
    from policy.transport.client import ZenohPolicyClient  # zenoh: loaded once the command line is read
    from policy.transport.wire import encode_request  # zenoh (the policy.transport package): likewise
    from runtime.policy_probe import wait_for_policy  # zenoh (the policy.transport package): likewise
    from runtime.zenoh_session import free_tcp_port  # zenoh: likewise

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    prefix = "bench"
    proc = child_process.spawn([sys.executable, "-m", "runtime.bench.runtime_suite", "--serve", endpoint, "--prefix", prefix,
                             "--reply-size", str(_reply_size())], stdout=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))
    try:
        line = proc.stdout.readline()
        if "READY" not in line:
            raise RuntimeError(f"bench server did not start: {line!r}")
        rng = np.random.default_rng(0)
        image = rng.integers(0, 256, (args.size, args.size, 3), dtype=np.uint8)
        with ZenohPolicyClient(endpoint, prefix=prefix, timeout=2.0, jpeg_quality=args.jpeg) as client:
            wait_for_policy(client, endpoint, 0.5, 15.0, lambda _msg: None)
            obs = Observation(image=image, t_obs=time.monotonic(), instruction="put the red block on the blue plate")
            request_size = len(encode_request(1, image, obs.instruction, None, options={"deadline_s": 2.0},
                                              jpeg_quality=args.jpeg))
            ping_payload = bytes(request_size)
            session = client.session
            policy_ms: list[float] = []
            ping_ms: list[float] = []
            server_ms: list[float] = []
            for i in range(args.warmup + args.requests):
                t0 = time.perf_counter()
                got = sum(1 for r in session.get(PING_KEY, payload=ping_payload, timeout=2.0) if r.ok is not None)
                t1 = time.perf_counter()
                chunk = client.infer(obs)
                t2 = time.perf_counter()
                if got != 1 or chunk.actions.shape != (16, 7):
                    raise RuntimeError("bench round trip failed")
                if i >= args.warmup:
                    ping_ms.append((t1 - t0) * 1e3)
                    policy_ms.append((t2 - t1) * 1e3)
                    server_ms.append(client.last_reply.server_ms)
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    enc = "jpeg q%d" % args.jpeg if args.jpeg else "raw"
    return [
        Row("zenoh ping (baseline)", statistics.median(ping_ms), _percentile(ping_ms, 99), len(ping_ms),
            f"{request_size} B -> {_reply_size()} B"),
        Row(f"policy infer ({enc})", statistics.median(policy_ms), _percentile(policy_ms, 99), len(policy_ms),
            f"{args.size}x{args.size} image -> 16x7 float32"),
        Row("  of which in server", statistics.median(server_ms), _percentile(server_ms, 99), len(server_ms),
            "decode + policy call + encode"),
    ]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="cogact-bench runtime", description=__doc__.split("\n\n")[0])
    p.add_argument("--requests", type=int, default=300)
    p.add_argument("--warmup", type=int, default=30)
    p.add_argument("--size", type=int, default=224)
    p.add_argument("--jpeg", type=int, default=None, metavar="QUALITY")
    p.add_argument("--blocks", type=int, default=6, help="transport comparison: interleaved blocks per transport")
    p.add_argument("--per-block", type=int, default=100, help="transport comparison: requests per block")
    p.add_argument("--compare-warmup", type=int, default=50, help="transport comparison: warm-up requests")
    p.add_argument("--no-compare", action="store_true", help="skip the comparison with openpi's transport")
    p.add_argument("--serve", metavar="ENDPOINT", help=argparse.SUPPRESS)
    p.add_argument("--prefix", default="bench", help=argparse.SUPPRESS)
    p.add_argument("--reply-size", type=int, default=0, help=argparse.SUPPRESS)
    add_arguments(p)
    args = p.parse_args(argv)
    if not args.no_e2e and end_to_end_rows not in END_TO_END_HOOKS:
        END_TO_END_HOOKS.append(end_to_end_rows)
    if args.serve:
        return serve(args.serve, args.prefix, args.reply_size)
    if not args.no_compare:
        # import cycle: runtime.bench.transport imports this module
        from runtime.bench.transport import compare_transports, format_rows, stream_verdict

        compared = compare_transports(args.blocks, args.per_block, args.compare_warmup)
        print("transports against openpi's websocket + msgpack, client and server in separate processes, "
              f"{args.blocks} interleaved blocks of {args.per_block} requests each (runtime/bench/transport.py):")
        print("\n".join(format_rows(compared) + stream_verdict(compared)), flush=True)
        print()
    rows = transport_rows(args)
    for hook in END_TO_END_HOOKS:
        rows += hook(args)
    print(f"{'measurement':<28} {'median ms':>10} {'p99 ms':>10} {'n':>6}  note")
    for r in rows:
        print(f"{r.name:<28} {r.median_ms:>10.3f} {r.p99_ms:>10.3f} {r.n:>6}  {r.note}")
    base, pol = rows[0], rows[1]
    print(f"policy / baseline: median x{pol.median_ms / base.median_ms:.2f} "
          f"(+{pol.median_ms - base.median_ms:.3f} ms), p99 x{pol.p99_ms / base.p99_ms:.2f} "
          f"(+{pol.p99_ms - base.p99_ms:.3f} ms)")
    verdict = "meets" if pol.p99_ms < TARGET_P99_MS else "MISSES"
    print(f"transport p99 {pol.p99_ms:.3f} ms {verdict} the {TARGET_P99_MS:.0f} ms target "
          f"(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
