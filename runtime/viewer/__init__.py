"""`cogact-run --view` / `--view-save FILE.rrd`: the run streamed to rerun (https://rerun.io, the `view` extra).

One module per idea:

* runtime/viewer/tap.py: `SessionTap`, the calls a session hands its samples to (the recorder's interface), and
  `SessionTee`, a fan-out so the recorder and the viewer are both attached at the same points;
* runtime/viewer/queue.py: `ViewerTap`, the producer side (bounded queues, rate limits, drop-and-count: the control
  thread never waits) and the viewer thread that hands each sample to a `ViewerSink`;
* runtime/viewer/chunk_path.py: a chunk of 16 delta actions -> a 3-D path of 16 base-frame TCP positions;
* runtime/viewer/rerun_log.py: `RerunSink`, the entities and timeline written to rerun, and where they go
  (a spawned or named viewer, an .rrd file);
* runtime/viewer/attach.py: the viewer of one cogact-run session, built from its config.
"""
