"""``illc view``: a scene in rerun (its cloud, the expert's and SPTA paths, the goal camera and
its RGB-D), saved as a recording or served to rerun's web viewer."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..progress import log_line


def add_parser(sub) -> argparse.ArgumentParser:
    """The ``view`` subcommand's arguments."""
    v = sub.add_parser("view", help="a scene in rerun: cloud, expert and SPTA paths, the goal camera and its RGB-D")
    v.add_argument("--scene", required=True, type=Path)
    v.add_argument("--save", type=Path, metavar="FILE.rrd", help="write a recording (open it with `rerun FILE.rrd`)")
    v.add_argument("--web", action="store_true", help="serve rerun's bundled web viewer on --bind:--port")
    v.add_argument("--port", type=int, default=9090, help="web viewer port (gRPC on the next one; default 9090)")
    v.add_argument(
        "--bind",
        default="127.0.0.1",
        metavar="ADDR",
        help="address both viewer ports listen on (default 127.0.0.1: this machine only; 0.0.0.0: all)",
    )
    v.add_argument("--rate", type=int, default=8, help="SPTA paths to show (default 8)")
    return v


def run(args) -> int:
    """``illc view``: a scene's recording, saved or served; bad input is one line."""
    from ...viewer import ViewerError, open_recording, record_scene, web_url

    if bool(args.save) == bool(args.web):
        print("illc view: give one of --save FILE.rrd or --web", file=sys.stderr)
        return 2
    try:
        rec = open_recording(args.scene.name, args.save, args.port if args.web else None, bind=args.bind)
        got = record_scene(rec, args.scene, rate=args.rate)
        rec.flush()
        if args.save:
            rec.disconnect()
    except ViewerError as e:
        print(f"illc view: {e}", file=sys.stderr)
        return 1
    log_line(f"{args.scene}: {got['points']} points, {got['spta']} SPTA paths, the goal camera")
    if args.save:
        log_line(f"wrote {args.save} (rerun {args.save})")
        return 0
    log_line(f"web viewer on {web_url(args.port, args.bind)} (Ctrl-C ends it)")
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        return 0
