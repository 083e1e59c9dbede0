"""LeRobotDataset v3.0, both ways: what `cogact-run --record --record-format lerobot` and `cogact-demos --format
lerobot` write, and what `cogact-train --dataset PATH` reads (any local v3.0 dataset, whoever wrote it).

One module per idea:

* schema.py: the layout (paths, info.json, features, the index columns) and LeRobotFormatError;
* tables.py: the parquet / JSON files of meta/ and the data files' column types, written atomically;
* stats.py: per-episode statistics gathered while writing, and their aggregation into meta/stats.json;
* video.py: the camera stream as H.264 through PyAV, written frame by frame, read back by timestamp;
* writer.py: DatasetWriter / EpisodeWriter: episodes streamed to disk, committed one by one (crash-safe);
* live.py: a recording session as one episode, fed by runtime/recorder.py's writer thread;
* action_map.py: the declared, validated mapping of a dataset's columns onto CogACT's 7-D action;
* reader.py: a dataset's episodes as actions, instruction and frames (no lerobot needed);
* episode_cache.py: a dataset turned into the episode files training reads (policy/episodes.py).
"""
