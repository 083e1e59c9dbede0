"""Runs in .venv-openpi (openpi-client pins numpy < 2): the real openpi-client against `cogact-serve --openpi-listen`.

    .venv-openpi/bin/python tests/policy_transport/openpi_client_check.py --port PORT --image IMAGE.npy --calls 50

Prints one JSON object: the metadata, one reply's actions, the error a bad request raises, what an oversize message
gets, and the median round trip of `--calls` infers; the pytest side (test_openpi_server.py) checks it.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
import websockets
from openpi_client.websocket_client_policy import WebsocketClientPolicy

PROMPT = "put the red block on the blue plate"


def actions_summary(reply: dict) -> dict:
    a = reply["actions"]
    return {"shape": list(a.shape), "dtype": str(a.dtype), "finite": bool(np.isfinite(a).all()),
            "gripper": sorted({float(g) for g in a[:, 6]}), "timing": reply.get("server_timing")}


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--image", required=True)
    p.add_argument("--calls", type=int, default=50)
    args = p.parse_args()
    image = np.load(args.image)
    obs = {"observation/image": image, "observation/wrist_image": image, "observation/state": np.zeros(8),
           "prompt": PROMPT}
    out: dict = {}
    client = WebsocketClientPolicy(args.host, args.port)
    meta = client.get_server_metadata()
    out["metadata"] = {k: meta.get(k) for k in ("model_id", "protocol", "chunk_length", "action_dim", "action_frame",
                                                  "action_columns", "image_keys", "image_size", "prompt_key",
                                                  "max_request_bytes", "chunk_shape")}
    out["first"] = actions_summary(client.infer(obs))
    try:
        client.infer({**obs, "observation/image": image[:, :, :2]})
        out["bad_request"] = None
    except RuntimeError as e:
        out["bad_request"] = str(e)
    out["after_bad_request"] = actions_summary(client.infer(obs))  # same connection, still served
    times = []
    for _ in range(args.calls):
        t0 = time.perf_counter()
        client.infer(obs)
        times.append((time.perf_counter() - t0) * 1e3)
    out["round_trip_ms"] = {"median": statistics.median(times), "min": min(times), "max": max(times),
                            "calls": len(times)}
    big = np.zeros(int(meta["max_request_bytes"]) + 1, np.uint8)
    try:
        client.infer({**obs, "observation/wrist_image": big})
        out["oversize"] = None
    except websockets.exceptions.ConnectionClosed as e:
        out["oversize"] = {"code": e.rcvd.code if e.rcvd else None, "reason": e.rcvd.reason if e.rcvd else str(e)}
    out["after_oversize"] = actions_summary(WebsocketClientPolicy(args.host, args.port).infer(obs))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
