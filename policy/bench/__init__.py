"""The policy's benchmarks: suite.py (`cogact-bench policy`: DiT chunk latency against the reference sampler, the
small model end to end), precision.py (its `--precision bf16` rows), train.py (`cogact-bench train`)."""
