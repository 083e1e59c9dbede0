"""`cogact-run --sim-time ...`: one episode on simulated time (runtime/sim_time/session.py), faster than real time.

    cogact-run --robot realman_sim --sim-time [--instruction TEXT] [--seed N] [--duration S] [--latency-ms MS]
               [--policy scripted|small-model:FILE|...] [--image-size PX] [--record DIR]

--duration is simulated seconds (default 60); the episode ends earlier once the task is done. --latency-ms is the
simulated inference latency (default: the policy's own, measured on the first frame; pass it to repeat a run
exactly). --record DIR writes the episode in cogact-train's format (policy/episodes.py), next free index.
The summary is cogact-run's, plus the simulated / wall seconds, the speed-up and the command stream's sha256.
"""

from __future__ import annotations

import sys

from runtime.contracts.exit_codes import ExitCode


def next_index(folder) -> int:
    from policy.episodes import list_episodes, EPISODE_PATTERN  # torch (policy.normalization): only to count episodes

    try:
        paths = list_episodes(folder)
    except FileNotFoundError:
        return 0
    return max((int(EPISODE_PATTERN.match(p.name).group(1)) for p in paths), default=-1) + 1


def run_sim_time(args) -> int:
    # placo, pinocchio and zenoh: cogact-run imports this module, and --help and the YAML check come before them
    from runtime.app import LaunchError
    from runtime.sim_time.session import SimTimeOptions, SimTimeRun  # placo and zenoh: likewise
    from sim_mocks.tasks import UnknownTaskError  # fast start: the scene registry loads once a sim-time run starts

    def log(msg: str) -> None:
        print(f"cogact-run: {msg}", file=sys.stderr, flush=True)

    latency = getattr(args, "latency_ms", None)
    if latency is not None and not latency >= 0:
        log(f"error: --latency-ms must be >= 0, got {latency}")
        return int(ExitCode.BAD_CONFIG)
    if args.duration is not None and not args.duration > 0:
        log(f"error: --duration must be > 0 simulated seconds, got {args.duration}")
        return int(ExitCode.BAD_CONFIG)
    collector = None
    size = getattr(args, "image_size", None) or 224
    opts = SimTimeOptions(robot=args.robot, instruction=args.instruction, seed=args.seed,
                          duration_s=args.duration or 60.0, latency_s=None if latency is None else latency / 1e3,
                          policy=args.policy, precision=getattr(args, "precision", None), width=size, height=size,
                          status=not args.no_status)
    try:
        run = SimTimeRun(opts)
        if args.record:
            from runtime.sim_time.episode_writer import EpisodeCollector  # torch (policy.episodes): only with --record

            collector = opts.recorder = EpisodeCollector(run.instruction)
        with run:
            run.build()
            lat = f"{run.latency_s * 1e3:.0f} ms" + (f" (measured {run.measured_latency_s * 1e3:.1f} ms)"
                                                      if run.measured_latency_s is not None else "")
            log(f"simulated time: {run.cfg.name} seed {run.seed}, {run.instruction!r}, policy {run.cfg.policy.source}, "
                f"control {run.cfg.rates.control_hz:g} Hz, simulated latency {lat}")
            res = run.run()
            if collector is not None and len(collector):
                from policy.episodes import save_episode  # torch (through policy.normalization): only with --record

                i = next_index(args.record)
                path = save_episode(args.record, i, collector.episode({
                    "robot": run.cfg.name, "seed": run.seed, "action_frame": run.cfg.policy.action_frame,
                    "rotation": run.cfg.policy.rotation, "action_period_s": run.cfg.rates.policy_period_s,
                    "success": bool(res.outcome.task_success), "sim_time": True, "latency_s": run.latency_s}))
                log(f"recorded {len(collector)} steps to {path}")
    except (LaunchError, UnknownTaskError, ValueError) as e:
        log(f"error: {e}")
        return int(ExitCode.BAD_CONFIG)
    print(res.summary, file=sys.stderr)
    print(f"simulated time: {res.sim_s:.2f} s in {res.wall_s:.2f} s wall = {res.speedup:.2f}x real time; "
          f"latency {res.latency_s * 1e3:.0f} ms; command stream sha256 {res.digest[:16]}", file=sys.stderr)
    return int(res.outcome.code)
