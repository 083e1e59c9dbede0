"""The drivers' benchmarks (`cogact-bench drivers`, suite.py): realman.py (command period and jitter against the mock
controller), franka.py (franky streaming latency against the in-process loop of loop.py)."""
