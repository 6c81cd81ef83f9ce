"""``illc``: train, evaluate and run the paper's experiments.

illc train --algo {bc,gail,illc,closed-loop} --preset {cpu,paper,tiny} (--server ENDPOINT | --scenes DIR) --out RUN
illc eval --run RUN --split test --episodes 50 (--server ENDPOINT | --scenes DIR)
illc eval --baseline {expert,random,servo} ...
illc experiment {compare,ablation} --preset cpu (--server ENDPOINT | --scenes DIR) --out DIR
illc summarize "BC=RUN0/eval-test-prior,RUN1/eval-test-prior" "ILLC=RUN0/eval-test,RUN1/eval-test"
illc ensemble --out ENS RUN0 RUN1 RUN2     # other seeds of one method acting as one policy
"""

from __future__ import annotations

import argparse
import sys

import torch

from ..client import ECMSimError
from .commands import ensemble, experiment, plots, summarize, view
from .commands import eval as eval_cmd
from .commands import train as train_cmd
from .commands.common import Parser, check_paths, check_settings, config_from_args, connect, live_servers, one_line
from .progress import plain_output
from .run import RunFileError

COMMANDS = {
    "train": train_cmd,
    "eval": eval_cmd,
    "plots": plots,
    "experiment": experiment,
    "summarize": summarize,
    "view": view,
    "ensemble": ensemble,
}
"""Each subcommand's module (illc/commands/): ``add_parser(sub)``, ``run(args, ...)`` and,
where a command refuses bad input before connecting, ``check(args)``."""
LOCAL = ("summarize", "view", "ensemble")
"""The commands that need no server."""


def main(argv: list[str] | None = None) -> int:
    """Entry point: ``illc`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status.

    Bad input of any kind (an argument, a server, a run folder) ends in one line on stderr that
    says what to do; output that is not a terminal carries no ANSI escape codes.
    """
    with plain_output():
        return _main(argv)


def _main(argv: list[str] | None) -> int:
    """:func:`main` inside :func:`~.progress.plain_output`."""
    p = Parser(prog="illc", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    for module in COMMANDS.values():
        module.add_parser(sub)
    args = p.parse_args(argv)
    try:
        return _command(args)
    except RunFileError as e:  # a damaged or foreign weight file, named
        print(f"illc {args.command}: {e}", file=sys.stderr)
        return 1
    except SystemExit as e:
        # Each refusal names the command it ends, like argparse's own.
        if isinstance(e.code, str) and not e.code.startswith("illc "):
            raise SystemExit(f"illc {args.command}: {e.code}") from None
        raise


def _command(args) -> int:
    """Runs the parsed command; bad input is a one-line ``SystemExit`` or a 1 after one line."""
    module = COMMANDS[args.command]
    if args.command in LOCAL:
        return module.run(args)
    refused = module.check(args) if hasattr(module, "check") else None
    if refused is not None:
        return refused
    check_paths(args)
    if args.command in ("train", "experiment"):
        check_settings(config_from_args(args))
    torch.set_num_threads(max(1, torch.get_num_threads()))
    # Looked up once: the client's namespace and, for training, the pool both come from it.
    found = live_servers(args.server) if args.server else []
    try:
        with connect(args, found) as client:
            return module.run(args, client, found)
    except Exception as raised:
        # A protocol error may arrive wrapped (a collector re-raises what its env raised).
        e = raised
        while e is not None and not isinstance(e, ECMSimError):
            e = e.__cause__ or e.__context__
        if e is None:
            raise
        print(f"illc {args.command}: {one_line(args, e, found)}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
