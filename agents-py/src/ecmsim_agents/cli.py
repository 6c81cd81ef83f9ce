"""``ecmsim-agents``: inspect a server and measure the Python side of a step."""

from __future__ import annotations

import argparse
import json
import sys

from .client import Client


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    p = argparse.ArgumentParser(prog="ecmsim-agents", description=__doc__)
    p.add_argument("--endpoint", default=None, help="server endpoint (default $ECMSIM_ENDPOINT or tcp/127.0.0.1:7447)")
    p.add_argument("--config", default=None, help="Zenoh JSON5 config (TLS, user/password)")
    sub = p.add_subparsers(dest="command", required=True)
    sub.add_parser("info", help="print the server's info as JSON")
    args = p.parse_args(argv)
    with Client(args.endpoint, config_file=args.config) as c:
        if args.command == "info":
            json.dump(c.info(), sys.stdout, indent=2)
            print()
    return 0
