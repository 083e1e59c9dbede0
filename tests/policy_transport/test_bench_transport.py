"""`cogact-bench runtime`'s transport comparison runs every transport for real (server and clients in their own
processes, the openpi client from .venv-openpi) and prints one row each with the ratios to the openpi baseline.
Speed itself is the bench's to report, not this test's."""

from __future__ import annotations

import os

import pytest

from runtime.bench.transport import BASELINE, OPENPI_PYTHON, compare_transports, format_rows, stream_verdict

pytestmark = pytest.mark.slow


def test_every_transport_answers_and_the_table_has_its_ratios():
    if not OPENPI_PYTHON.is_file():
        if os.environ.get("CI") == "true":
            pytest.fail(f"{OPENPI_PYTHON} missing: scripts/setup.sh makes it")
        pytest.skip(f"{OPENPI_PYTHON} missing (run scripts/setup.sh)")
    before = set(os.listdir("/dev/shm")) if os.path.isdir("/dev/shm") else set()
    rows = compare_transports(blocks=2, per_block=5, warmup=2, sizes=((48, 64),))
    if os.path.isdir("/dev/shm"):  # the zenoh shm-on sessions' segments are gone with their processes
        assert not [f for f in set(os.listdir("/dev/shm")) - before if f.endswith(".zenoh")]
    assert [r.name for r in rows] == ["stream", "zenoh", "zenoh shm", BASELINE, "openpi -> cogact"]
    assert all(r.n == 10 and r.median_ms > 0 and r.p99_ms >= r.median_ms and r.requests_per_s > 0
               and r.client_cpu_ms > 0 for r in rows)
    lines = format_rows(rows)
    assert len(lines) == 6 and lines[1].startswith("48x64") and lines[1].count(" x") == 4  # four ratios per row
    verdict = stream_verdict(rows)
    assert len(verdict) == 1 and verdict[0].startswith("48x64: stream ")
