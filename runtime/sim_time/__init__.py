"""Simulated time: the runtime's session on the simulator's clock, lock-step, deterministic, faster than real time.

clock.py (SimClock: one member thread runs at a time), loop.py (LockstepLoop), latency.py (simulated inference
latency, computed off the clock), camera.py (camera and sim state on simulated time), session.py (building and
running one episode), cli.py (cogact-run --sim-time), episode_writer.py (what an episode records for training),
demos.py (cogact-demos); its benchmark is runtime/bench/simtime.py (cogact-bench simtime). runtime/contracts/clock.py
holds the Clock protocol, runtime/monotonic_clock.py the monotonic clock that real-time runs keep.
"""
