"""`cogact-bench drivers` (franka part): franky streaming against franky-sim, per stream mode.

For each stream mode of drivers/franka/streaming.py, a fresh FrankaDriver connection streams a smooth joint
trajectory (joints 1 and 4: q0 + A sin(2 pi f t)) at `--hz`, then a series of small step targets. Printed:
- period: the achieved command period, median / p99 (ms), and jitter = p99 - median;
- call: wall time of one `driver.command()` (ms, median / p99);
- lag_cmd: |q_d - q_target| max over joints (rad, median / p99): how far the position libfranka sends to the robot
  trails the streamed target (franky's planning);
- err_meas: |q - q_target| (rad, median / p99): tracking error of the measured joints (adds the simulated joint
  controller's lag: franky-sim's PD with kv / kp = 0.1 s, much softer than a real FR3);
- latency: after a step target is commanded, the robot time until the robot state's q_d moves toward it
  (command -> state reflects it), median / p99 (ms); and until the measured q moves 1 mrad;
- baseline: the same absolute-deadline loop at `--hz` with no driver (drivers/bench/loop.py), first, in the same
  run; each mode's jitter is also given as a ratio to the baseline's;
- rtf: simulated robot time / wall time during the run (franky-sim is a Python 1 kHz loop; below 1 on a loaded host).

The trajectory and the latencies run on the robot's clock (RobotState.time), so a simulator slower than real time
sees what a real-time robot would; the command period and call cost are wall-clock (the host side).

Usage: python -m drivers.bench.franka [--modes joint_motion,joint_velocity,impedance] [--hz 500] [--seconds 3]
       [--host 127.0.0.1 (use a running franky-sim instead of starting one)]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from drivers.bench.loop import baseline_loop
from runtime.config.schema import FrankyDriver
from runtime.contracts import JointCommand
from runtime.contracts.devices import DriverError
from runtime.vendor_limits import FR3

SINE_JOINTS = (0, 3)


def _ms(a) -> str:
    a = np.asarray(a, dtype=float) * 1e3
    return f"{np.median(a):7.3f} / {np.percentile(a, 99):7.3f}"


def _rad(a) -> str:
    a = np.asarray(a, dtype=float)
    return f"{np.median(a):.4f} / {np.percentile(a, 99):.4f}"


def run_mode(host: str, mode: str, hz: float, seconds: float, amplitude: float, freq: float,
             steps: int, rdf: float) -> dict:
    from drivers.franka.driver import FrankaDriver  # franky: loaded once the command line is read

    cfg = FrankyDriver(type="franky", host=host, realtime="ignore", relative_dynamics_factor=rdf,
                       gripper="none", auto_recover=True)
    drv = FrankaDriver(cfg, FR3, stream=mode, command_period=1.0 / hz)
    drv.connect()
    robot = drv.robot
    try:
        q0 = drv.read_state().q.copy()
        period = 1.0 / hz
        w = 2 * np.pi * freq
        sends, calls, lag, err = [], [], [], []
        s0 = robot.state
        wall0, robot0 = time.monotonic(), s0.time.to_msec()
        t_next = wall0
        s = s0
        while True:
            now = time.monotonic()
            # the trajectory runs on the robot's clock (state.time), so a simulator slower than real time (rtf < 1
            # on a loaded host) sees the same trajectory a real robot would
            t = (s.time.to_msec() - robot0) / 1e3
            if t > seconds or now - wall0 > 6 * seconds:
                break
            q, dq = q0.copy(), np.zeros(7)
            ramp = min(1.0, t / 0.5)  # fade the sine in over 0.5 s
            for j in SINE_JOINTS:
                q[j] += ramp * amplitude * np.sin(w * t)
                dq[j] = ramp * amplitude * w * np.cos(w * t)
            c0 = time.perf_counter()
            drv.command(JointCommand(q, dq, np.zeros(7), now))
            calls.append(time.perf_counter() - c0)
            sends.append(now)
            s = robot.state
            if t > 1.0:
                lag.append(np.abs(np.asarray(s.q_d) - q).max())
                err.append(np.abs(np.asarray(s.q) - q).max())
            t_next += period
            time.sleep(max(0.0, t_next - time.monotonic()))
        rtf = (robot.state.time.to_msec() - robot0) / 1e3 / (time.monotonic() - wall0)

        # step latency: hold, then step joint 7 by +-0.05 rad and watch q_d / q move
        lat_d, lat_q = [], []
        hold = drv.read_state().q.copy()
        for k in range(steps):
            base = np.asarray(robot.state.q_d, dtype=float).copy()
            target = hold.copy()
            target[6] += 0.05 if k % 2 == 0 else 0.0
            q_start = np.asarray(robot.state.q, dtype=float)[6]
            sign = np.sign(target[6] - base[6]) or 1.0
            r0 = robot.state.time.to_msec()
            t0 = time.monotonic()
            got_d = got_q = None
            while time.monotonic() - t0 < 4.0 and (got_d is None or got_q is None):
                drv.command(JointCommand(target, np.zeros(7), np.zeros(7), time.monotonic()))
                s = robot.state
                elapsed = (s.time.to_msec() - r0) / 1e3  # robot time since the command
                if got_d is None and sign * (s.q_d[6] - base[6]) > 1e-5:
                    got_d = elapsed
                if got_q is None and sign * (s.q[6] - q_start) > 1e-3:
                    got_q = elapsed
                time.sleep(period)
            if got_d is not None:
                lat_d.append(got_d)
            if got_q is not None:
                lat_q.append(got_q)
            r_settle = robot.state.time.to_msec()
            while robot.state.time.to_msec() - r_settle < 300:  # let it settle at the target (robot time)
                drv.command(JointCommand(target, np.zeros(7), np.zeros(7), time.monotonic()))
                time.sleep(period)
        return {"mode": mode, "periods": np.diff(sends), "calls": calls, "lag": lag, "err": err,
                "lat_d": lat_d, "lat_q": lat_q, "rtf": rtf, "errors": len(drv.errors_seen)}
    finally:
        drv.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m drivers.bench.franka", description="franky streaming against franky-sim")
    p.add_argument("--modes", default="joint_motion,joint_velocity,impedance")
    p.add_argument("--hz", type=float, default=500.0)
    p.add_argument("--seconds", type=float, default=3.0)
    p.add_argument("--amplitude", type=float, default=0.15, help="rad")
    p.add_argument("--freq", type=float, default=0.5, help="Hz")
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--rdf", type=float, default=0.5, help="franky relative dynamics factor")
    p.add_argument("--host", default=None, help="a running franky-sim; default: start one")
    args = p.parse_args(argv)
    if not 100 <= args.hz <= 1000:
        p.error(f"--hz must be in [100, 1000], got {args.hz}")
    if args.seconds <= 1.0:
        p.error(f"--seconds must be above 1 (the first second ramps the sine in), got {args.seconds}")
    code = 0

    sim = None
    host = args.host
    if host is None:
        from sim_mocks.franka_sim.process import FrankaSimProcess  # MuJoCo and franky-sim: only without --host

        sim = FrankaSimProcess(camera=False)
        host = sim.start()
    try:
        print(f"franky streaming vs franky-sim at {host}: {args.hz:g} Hz, {args.seconds:g} s sine "
              f"(A={args.amplitude} rad, f={args.freq} Hz on joints 1 and 4), rdf={args.rdf}, {args.steps} steps")
        print(f"{'mode':15s} {'period ms med/p99':>19s} {'jitter ms':>9s} {'call ms med/p99':>19s} "
              f"{'lag_cmd rad':>15s} {'err_meas rad':>15s} {'lat q_d ms':>19s} {'lat q ms':>19s} {'rtf':>5s}")
        base = baseline_loop(1.0 / args.hz, max(2, int(args.seconds * args.hz)))
        base_jitter = (np.percentile(base, 99) - np.median(base)) * 1e3
        print(f"{'baseline loop':15s} {_ms(base):>19s} {base_jitter:9.3f}   (the same deadline loop, no driver)")
        for mode in args.modes.split(","):
            try:
                r = run_mode(host, mode.strip(), args.hz, args.seconds, args.amplitude, args.freq, args.steps,
                             args.rdf)
            except DriverError as e:  # one mode refused by franky's planner: say so, measure the others
                print(f"{mode.strip():15s} failed: {e}")
                code = 1
                continue
            per = np.asarray(r["periods"])
            jitter = (np.percentile(per, 99) - np.median(per)) * 1e3
            lat_d = _ms(r["lat_d"]) if r["lat_d"] else "    n/a"
            lat_q = _ms(r["lat_q"]) if r["lat_q"] else "    n/a"
            print(f"{r['mode']:15s} {_ms(per):>19s} {jitter:9.3f} {_ms(r['calls']):>19s} {_rad(r['lag']):>15s} "
                  f"{_rad(r['err']):>15s} {lat_d:>19s} {lat_q:>19s} {r['rtf']:5.2f}"
                  f"  jitter x{jitter / max(base_jitter, 1e-6):.1f} baseline"
                  + (f"  ({r['errors']} controller errors)" if r["errors"] else ""))
    finally:
        if sim is not None:
            sim.stop()
    return code


if __name__ == "__main__":
    raise SystemExit(main())
