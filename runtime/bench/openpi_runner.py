"""The openpi side of `cogact-bench runtime`: the real `openpi-client` (WebsocketClientPolicy), run by the
interpreter of .venv-openpi (openpi-client pins numpy < 2), so it imports nothing of this project.

    .venv-openpi/bin/python runtime/bench/openpi_runner.py --port PORT --height H --width W

Speaks the bench's runner protocol on stdin / stdout (runtime/bench/transport.py): prints {"ready": true} once
connected, then for each line "N" runs N infers of one H x W x 3 uint8 image + prompt and prints one JSON line
{"lat_ms": [...], "cpu_s": process CPU seconds, "wall_s": ...}; "quit" ends it.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
from openpi_client.websocket_client_policy import WebsocketClientPolicy

PROMPT = "put the red block on the blue plate"


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--height", type=int, required=True)
    p.add_argument("--width", type=int, required=True)
    args = p.parse_args()
    image = np.random.default_rng(0).integers(0, 256, (args.height, args.width, 3), dtype=np.uint8)
    client = WebsocketClientPolicy(args.host, args.port)
    obs = {"observation/image": image, "prompt": PROMPT}
    client.infer(obs)
    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        if line.strip() == "quit":
            break
        n = int(line)
        lat = []
        cpu0, wall0 = time.process_time(), time.perf_counter()
        for _ in range(n):
            t0 = time.perf_counter()
            reply = client.infer(obs)
            lat.append((time.perf_counter() - t0) * 1e3)
            if reply["actions"].shape != (16, 7):
                raise RuntimeError(f"openpi reply with actions {reply['actions'].shape}")
        print(json.dumps({"lat_ms": lat, "cpu_s": time.process_time() - cpu0, "wall_s": time.perf_counter() - wall0}),
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
