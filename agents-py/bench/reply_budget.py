"""Peak server memory under the largest requests the limits allow, beside a stepping client.

Sends the request that once grew the server to 23.7 GB (256 demonstrations of 1280×1024 frames),
the largest group the reply budget admits at 1280×1024, and steps it, while another client steps a
small group; prints the server's peak RSS (VmHWM) and what each request got.

Usage: python agents-py/bench/reply_budget.py --scenes out/benchmark [--max-reply-bytes N]
"""

from __future__ import annotations

import argparse
import json
import threading
import time
from pathlib import Path

import numpy as np

from ecmsim_agents import Client, ServerError
from ecmsim_agents.server import ServerProcess


def peak_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmHWM")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--scenes", required=True)
    p.add_argument("--max-reply-bytes", type=int, default=256 << 20)
    args = p.parse_args()
    out: dict = {"max_reply_bytes": args.max_reply_bytes}
    with ServerProcess(args.scenes, args=("--renderer", "cpu", "--max-reply-bytes", str(args.max_reply_bytes))) as s:
        pid = s.process.pid
        out["rss_loaded_mb"] = peak_rss_mb(pid)
        stop, steps = threading.Event(), [0]

        def stepper() -> None:
            with Client(s.endpoint, timeout=60) as c, c.create_group(4, split="train", width=160, height=128) as g:
                g.reset(seed=0)
                while not stop.is_set():
                    g.step(np.zeros((4, 6), np.float32))
                    steps[0] += 1

        t = threading.Thread(target=stepper)
        t.start()
        with Client(s.endpoint, timeout=120) as c:
            t0 = time.monotonic()
            r = c.demos(split="train", rate=256, seed=0, start=0, count=256, observations=True, width=1280, height=1024)
            out["demos_1280x1024"] = {
                "asked": 256,
                "got": len(r["demos"]),
                "seconds": round(time.monotonic() - t0, 2),
            }
            px = 1280 * 1024 * 7
            fit = (args.max_reply_bytes - 4 * 160) // px
            try:
                c.create_group(fit + 1, split="train", width=1280, height=1024)
                out["create_over_budget"] = "accepted (unexpected)"
            except ServerError as e:
                out["create_over_budget"] = e.code
            with c.create_group(int(fit), split="train", width=1280, height=1024) as g:
                g.reset(seed=1)
                for _ in range(3):
                    g.step(np.zeros((int(fit), 6), np.float32))
            out["largest_group_1280x1024"] = int(fit)
        stop.set()
        t.join()
        out["stepping_client_steps"] = steps[0]
        out["peak_rss_mb"] = round(peak_rss_mb(pid), 1)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
