"""cogact-bench control's carry-over of the tick to the machine issue 15 recorded its baseline on: the same-run ratio
times the recorded figures."""

import numpy as np

from runtime.bench.control import BASELINE_RECORDED_TICK_US, recorded_scale


def test_the_recorded_scale_is_the_same_run_ratio_times_the_recorded_baseline():
    before = np.linspace(100.0, 300.0, 1001)  # median 200, p99 298
    now = before / 2.0
    line = recorded_scale(now, before, "b52179f0")
    med, p99 = BASELINE_RECORDED_TICK_US
    assert f"tick median {med / 2:.0f} us, p99 {p99 / 2:.0f} us" in line
    assert "ran b52179f0 at 200 / 298 us" in line
