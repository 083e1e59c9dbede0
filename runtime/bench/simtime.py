"""`cogact-bench simtime`: how much faster than real time a simulated-time session runs, alone and in parallel.

    cogact-bench simtime [--robots realman_sim,franka_sim] [--seconds 20] [--latency-ms 50] [--policy scripted]
                         [--parallel 2] [--image-size 224]

One row per robot: one episode of the policy (default the profile's: the shipped small model; `--policy scripted`
for the expert) on simulated time, the profile's own
control rate, camera frames rendered as the policy needs them; the episode ends when the task is done or after
--seconds of simulated time. Columns: simulated seconds, wall seconds of the loop (build excluded), the speed-up
(simulated / wall), this process's CPU seconds and the speed-up per CPU second (what it would be with a core to
itself: the machine is shared, so the wall figure moves with the load; the 1-minute load average is printed), the
frames rendered and how long simulated time stood waiting for the policy and the renderer past the latency (they
run on their own threads while the control loop ticks). The parallel row runs --parallel episodes (seeds 0..P-1) in separate
processes at once: total simulated seconds per wall second, build included and excluded.
"""

from __future__ import annotations

import argparse
import os
import time

from runtime import child_process


def _episode(job: dict) -> dict:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from runtime.sim_time.session import SimTimeOptions, SimTimeRun  # placo and zenoh: loaded in the worker

    t_start = time.perf_counter()
    opts = SimTimeOptions(robot=job["robot"], seed=job["seed"], duration_s=job["seconds"],
                          latency_s=job["latency_s"], policy=job.get("policy"), width=job["size"], height=job["size"])
    with SimTimeRun(opts) as run:
        run.build()
        cpu0 = time.process_time()
        res = run.run()
        cpu = time.process_time() - cpu0
        return {"robot": job["robot"], "seed": job["seed"], "hz": run.cfg.rates.control_hz, "sim_s": res.sim_s,
                "wall_s": res.wall_s, "cpu_s": cpu, "loop_cpu_s": run.session._loop.stats.loop_cpu_s, "stall_s": run.parts.worker.client.stall_s, "renders": run.camera.renders,
                "done": bool(res.outcome.task_success), "latency_s": res.latency_s,
                "total_wall_s": time.perf_counter() - t_start, "digest": res.digest[:12]}


def _row(r: dict) -> str:
    return (f"  {r['robot']:<12} {r['hz']:5.0f} Hz  sim {r['sim_s']:6.2f} s  wall {r['wall_s']:6.2f} s  "
            f"x{r['sim_s'] / r['wall_s']:5.2f} real time   cpu {r['cpu_s']:6.2f} s (loop thread {r['loop_cpu_s']:5.2f} s)  "
            f"x{r['sim_s'] / r['cpu_s']:5.2f} per cpu-s   {r['renders']} frames, waited {r['stall_s']:5.2f} s for policy + render  "
            f"task {'done' if r['done'] else 'not done'}  cmd sha {r['digest']}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cogact-bench simtime", description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", default="realman_sim,franka_sim")
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per episode at most")
    ap.add_argument("--latency-ms", type=float, default=50.0, help="simulated policy latency")
    ap.add_argument("--policy", default=None,
                    help="policy override, e.g. scripted (default: the profile's, the shipped small model)")
    ap.add_argument("--parallel", type=int, default=2, help="episodes at once in separate processes (0: skip)")
    ap.add_argument("--image-size", type=int, default=224)
    a = ap.parse_args(argv)
    robots = [r.strip() for r in a.robots.split(",") if r.strip()]
    base = {"seconds": a.seconds, "latency_s": a.latency_ms / 1e3, "policy": a.policy, "size": a.image_size}
    print(f"simulated-time sessions ({os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}), "
          f"latency {a.latency_ms:g} ms, images {a.image_size} px")
    for robot in robots:
        print(_row(_episode({**base, "robot": robot, "seed": 0})), flush=True)
    if a.parallel > 0:
        robot = robots[0]
        jobs = [{**base, "robot": robot, "seed": s} for s in range(a.parallel)]
        t0 = time.perf_counter()
        with child_process.worker_pool(a.parallel) as pool:
            rows = pool.map(_episode, jobs)
        wall = time.perf_counter() - t0
        sim = sum(r["sim_s"] for r in rows)
        loop_wall = max(r["wall_s"] for r in rows)
        print(f"  {a.parallel} processes of {robot} at once: {sim:.2f} simulated s in {wall:.2f} s wall with start-up "
              f"= x{sim / wall:.2f}; x{sim / loop_wall:.2f} over the slowest loop ({loop_wall:.2f} s); "
              f"tasks done {sum(r['done'] for r in rows)}/{len(rows)} (load average now {os.getloadavg()[0]:.2f})")
        for r in rows:
            print("  " + _row(r))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
