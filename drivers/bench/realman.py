"""Realman driver timing against the mock controller (`cogact-bench drivers` runs `main`).

Streams a smooth joint excursion with `movej_canfd` at the command period (10 ms) through the real RealmanDriver to
the mock controller process over loopback TCP, reading the state from the UDP push every tick, and prints:
- the command period actually achieved (median, p99) and its jitter |interval - period| (median, p99), against a
  baseline run in the same command: the same absolute-deadline loop with no driver (what the OS scheduler gives);
- the cost of one read_state() and one command() call;
- the UDP push interval as received;
- tracking error |q_measured(t) - q_commanded(t - lag)| for lag 0 and 2 ticks (median, p99, max, deg).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from drivers.bench.loop import baseline_loop, wait_until
from drivers.realman.driver import RealmanDriver
from drivers.realman.smooth_stream import smooth_offsets
from runtime.contracts import JointCommand
from sim_mocks.realman_controller.launch import start_mock_controller


def _ms(label: str, samples_s, baseline: float | None = None) -> float:
    a = np.asarray(samples_s, dtype=float) * 1e3
    med, p99 = float(np.median(a)), float(np.percentile(a, 99))
    text = f"  {label:<38} median {med:8.3f} ms   p99 {p99:8.3f} ms"
    if baseline is not None and baseline > 0:
        text += f"   p99 x{p99 / baseline:.2f} vs baseline"
    print(text)
    return p99


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="cogact-bench drivers (realman)", description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=3.0)
    p.add_argument("--period", type=float, default=0.01, help="command period, s (<= 0.010 for high-follow)")
    p.add_argument("--realtime", action="store_true", help="start the mock with --realtime (spin-wait pacing)")
    p.add_argument("--stale-after-s", type=float, default=0.5,
                   help="driver staleness limit (default loosened for shared machines; a robot uses 3 periods)")
    args = p.parse_args(argv)
    period, n = args.period, int(round(args.seconds / args.period))

    print(f"realman driver vs mock controller: {n} frames at {1000 * period:.1f} ms")
    base = baseline_loop(period, n)
    mock = start_mock_controller(["--seed", "0"] + (["--realtime"] if args.realtime else []))
    try:
        drv = RealmanDriver(mock.driver_config(command_period_s=period), stale_after_s=args.stale_after_s)
        drv.connect()
        try:
            q0 = drv.read_state().q
            amp = np.radians([8, -6, 8, 6, 10, 8, 15])
            sent, meas, t_send, t_read, t_cmd = [], [], [], [], []
            push = drv.push_receiver()
            n_push0 = len(push.arrivals)
            t0 = time.perf_counter()
            for k in range(n + 1):
                wait_until(t0 + k * period)
                a = time.perf_counter()
                st = drv.read_state()
                b = time.perf_counter()
                off, vel = smooth_offsets(k * period, args.seconds, amp)
                drv.command(JointCommand(q=q0 + off, dq=vel, ddq=np.zeros(7), t=time.monotonic()))
                c = time.perf_counter()
                t_read.append(b - a)
                t_cmd.append(c - b)
                t_send.append(c)
                sent.append(q0 + off)
                meas.append(st.q)
            arrivals = list(push.arrivals)[n_push0:]
            polls, warns = drv.polls, drv.step_warnings
        finally:
            drv.close()
    finally:
        mock.stop()

    intervals = np.diff(t_send)
    base_jit = np.abs(base - period)
    print("command period")
    _ms("baseline loop (no driver) interval", base)
    _ms("driver movej_canfd interval", intervals)
    bj = float(np.percentile(base_jit, 99)) * 1e3
    _ms("baseline jitter |interval - period|", base_jit)
    _ms("driver jitter |interval - period|", np.abs(intervals - period), baseline=bj)
    print("call cost")
    _ms("read_state()", t_read)
    _ms("command()", t_cmd)
    print("UDP state push")
    if len(arrivals) > 2:
        _ms(f"push interval (cycle {max(1, round(period / 0.005))} x 5 ms)", np.diff(arrivals))
    print(f"  state polls (push stale) {polls}   step warnings {warns}")
    print("tracking error (deg)")
    c, m = np.array(sent), np.array(meas)
    for lag in (0, 2):
        e = np.degrees(np.max(np.abs(m[lag:] - c[: len(c) - lag]), axis=1))
        print(f"  lag {lag} ticks                             median {np.median(e):8.3f}      p99 "
              f"{np.percentile(e, 99):8.3f}      max {e.max():8.3f}")
    peak = np.degrees(np.max(np.abs(amp))) * math.pi / args.seconds
    print(f"  (trajectory peak joint speed {peak:.1f} deg/s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
