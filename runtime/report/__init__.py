"""`cogact-report RECORDING`: the pictures of one recorded session (a `cogact-run --record` log), written as PNGs
with a report.md index.

One module per picture group, each with a typed compute step (numbers only, tested against the recording) and a
plot step (matplotlib, Agg backend):

    tracking.py          commanded minus measured joint positions over time, and the TCP position error (mm)
    joints.py            joint positions and speeds against the limits the session enforced
    policy_timing.py     policy latency (t_received - t_obs, server infer_ms) and chunk age at use
    ensemble_weights.py  the adaptive ensemble's weights per policy step, recomputed from the recorded chunks
    safety_events.py     safety events on the time axis and a count per kind
    settings.py          where the limits and the ensemble settings come from (meta.json or the robot YAML)
    builder.py           loads the recording, runs every group, writes report.md
"""

from runtime.report.builder import NotARecording, Report, build_report

__all__ = ["NotARecording", "Report", "build_report"]
