"""The runtime's benchmarks (`cogact-bench control|runtime|simtime`, runtime/cli/bench.py dispatches to them).

control.py       motion-core stage timing against a baseline commit, filter / IK solvers, loop deadline misses
runtime_suite.py policy transport round trip against raw zenoh; end_to_end.py adds observation-to-command latency
transport.py     the project's transports against openpi's websocket + msgpack (openpi_runner.py runs its client)
simtime.py       simulated-time session speed-up over real time, alone and in parallel
machine.py       the machine-load line every suite prints before and after
"""
