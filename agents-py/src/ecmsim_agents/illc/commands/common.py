"""What every ``illc`` command shares: argument types, the server to talk to (``connect``), the
config a command line makes (``config_from_args``, ``apply_sets``), and the checks that refuse
bad input as one line before a server is asked for anything."""

from __future__ import annotations

import argparse
import contextlib
import json
import re
import tempfile
from pathlib import Path

from ...client import Client, ECMSimError, NoServerError, discover
from ...server import ServerProcess
from ..presets import FLAT_NAMES, REMOVED_AT, REMOVED_FIELDS, Config, field_paths, preset
from ..train import check_config, load_prior


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line that says where the help is (argparse's own
    prints the whole usage first)."""

    def error(self, message: str):
        """Exits with status 2 and one line."""
        self.exit(2, f"{self.prog}: {message} (see `{self.prog} --help`)\n")


def endpoint(value: str) -> str:
    """``--server``: a Zenoh endpoint, ``PROTOCOL/ADDRESS``."""
    if not re.fullmatch(r"[a-z][a-z0-9-]*/\S+", value):
        raise argparse.ArgumentTypeError(
            f"{value!r} is not an endpoint: give PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447"
        )
    return value


def positive(value: str) -> int:
    """A count of at least 1."""
    try:
        n = int(value)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"{value!r}: give a whole number ≥ 1")
    return n


def live_servers(endpoint: str) -> list[dict]:
    """The servers behind ``endpoint`` (a router or a server), or none if it cannot be reached
    (the call that follows then fails with its own clear error)."""
    try:
        return discover(endpoint, timeout=2.0)
    except ECMSimError:
        return []


@contextlib.contextmanager
def connect(args, found: list[dict] | None = None):
    """A client of ``--server`` (the ``default`` namespace, else the first live server behind
    it; ``found``: those servers, when the caller has already looked), or of a server started
    here on ``--scenes``."""
    if args.server:
        found = live_servers(args.server) if found is None else found
        names = [s["namespace"] for s in found]
        namespace = "default" if "default" in names or not names else names[0]
        with Client(args.server, namespace=namespace, timeout=120.0) as c:
            yield c
    elif args.scenes:
        with tempfile.TemporaryDirectory(prefix="illc-serve-") as tmp:
            log = Path(tmp) / "serve.log"
            try:
                server = ServerProcess(args.scenes, args=("--renderer", args.renderer), log=log)
            except ECMSimError as e:
                # The server's own error says why (a scene that does not load, a renderer).
                raise ECMSimError(f"{e}: {serve_error(log)}") from e
            with server, Client(server.endpoint, timeout=120.0) as c:
                yield c
    else:
        raise SystemExit("give --server ENDPOINT or --scenes DIR")


def serve_error(log: Path) -> str:
    """What ``ecmsim serve`` said as it failed, on one line: its error and first cause (anyhow's
    ``Error: …`` and ``Caused by:``), without the backtrace."""
    text = log.read_text(errors="replace").split("Stack backtrace:")[0]
    lines = [x.strip() for x in text.splitlines() if x.strip()]
    start = next((i for i, x in enumerate(lines) if x.startswith("Error:")), None)
    if start is None:
        return lines[-1] if lines else "(it said nothing)"
    causes = [re.sub(r"^\d+:\s*", "", x) for x in lines[start + 1 :] if x != "Caused by:"]
    return ": ".join([lines[start].removeprefix("Error:").strip(), *causes[:1]])


def server_args(p: argparse.ArgumentParser) -> None:
    """``--server`` or ``--scenes`` (a server started here), and its renderer."""
    p.add_argument("--server", type=endpoint, help="endpoint of a running ecmsim server")
    p.add_argument("--scenes", help="scene set: start a server on it for this command")
    p.add_argument("--renderer", default="auto", help="renderer of a server started here")


def overrides(p: argparse.ArgumentParser) -> None:
    """The config's options: the common ones by name, any field by ``--set PATH=VALUE``."""
    p.add_argument("--seed", type=int)
    p.add_argument("--iterations", type=int)
    p.add_argument("--max-minutes", type=float)
    p.add_argument("--bc-epochs", type=int)
    p.add_argument("--spta-rate", type=int)
    p.add_argument("--num-envs", type=positive)
    p.add_argument("--no-depth", action="store_true", help='RGB only (the "w/o depth" ablation)')
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="PATH=VALUE",
        help="override a config field by its path (illc/presets.py), e.g. --set net.pool=spatial --set bc.mirror=true",
    )


def config_from_args(args) -> Config:
    """The config of a ``train`` or ``experiment`` command line: the preset, its options, ``--set``."""
    cfg = preset(
        args.preset,
        {
            "seed": args.seed,
            "adversarial.iterations": args.iterations,
            "adversarial.max_minutes": args.max_minutes,
            "bc.epochs": args.bc_epochs,
            "bc.spta_rate": args.spta_rate,
            "rollout.num_envs": args.num_envs,
        },
    )
    changes: dict = {}
    if args.spta_rate is not None:
        # `--spta-rate N` is this run's offline rate whatever it trains, closed-loop's too.
        changes["rounds.offline_spta"] = -1
    if getattr(args, "algo", None):
        changes["algo"] = args.algo
    if getattr(args, "prior", None):
        changes["prior"] = str(args.prior)
    if args.no_depth:
        changes["net.use_depth"] = False
    return apply_sets(cfg.updated(changes), args.set)


def apply_sets(cfg: Config, sets: list[str]) -> Config:
    """``PATH=VALUE`` overrides (``bc.epochs=10``), each VALUE parsed as JSON (bare words stay
    strings) and of the field's type. A flat name of an earlier version is refused with its path
    now; a removed one with the tag that had it."""
    known = field_paths(cfg)
    changes = {}
    for item in sets:
        key, sep, raw = item.partition("=")
        if sep and key in FLAT_NAMES:
            raise SystemExit(f"--set {item!r}: {key} is now {FLAT_NAMES[key]} (--set {FLAT_NAMES[key]}={raw})")
        if sep and key in REMOVED_FIELDS:
            raise SystemExit(f"--set {item!r}: {key} was removed ({REMOVED_AT}); fields: {', '.join(known)}")
        if not sep or key not in known:
            raise SystemExit(f"--set {item!r}: expected PATH=VALUE with PATH one of {', '.join(known)}")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        old = cfg.get(key)
        if isinstance(old, bool) != isinstance(value, bool) or (
            not isinstance(old, bool)
            and not isinstance(value, type(old))
            and not (type(old) is float and type(value) is int)
        ):
            raise SystemExit(f"--set {item!r}: {key} is a {type(old).__name__}")
        changes[key] = float(value) if type(old) is float else value
    return cfg.updated(changes)


def one_line(args, e: ECMSimError, found: list[dict]) -> str:
    """A protocol error as one line, not a traceback: what failed, where, and how to go on."""
    msg = " ".join(str(e).split())
    if not args.server:
        msg += f" (server: a server started on {args.scenes})"
    elif args.server not in msg:  # the endpoint once: the client's errors name it already
        msg += f" (server: {args.server})"
    if isinstance(e, NoServerError) and args.server and not found:
        msg += (
            f"; start one with `ecmsim serve --scenes DIR --listen {args.server}` (behind a router: "
            f"`--connect {args.server}`), or give --scenes DIR instead of --server"
        )
    if args.command == "train":
        ckpt = args.out / "checkpoint.pt"
        # Resuming is promised only where there is something to resume from.
        if ckpt.is_file():
            msg += f"; `illc train` with the same arguments resumes from {ckpt}"
        elif args.out.is_dir():
            msg += f"; no checkpoint yet: `illc train` with the same arguments starts {args.out} again"
    return msg


def check_paths(args) -> None:
    """Folders and files named on the command line, checked before a server is asked for anything."""
    scenes = getattr(args, "scenes", None)
    if scenes and not (Path(scenes) / "manifest.toml").is_file():
        what = "no manifest.toml, not a scene set" if Path(scenes).is_dir() else "no such folder"
        raise SystemExit(f"--scenes {scenes}: {what} (make one with `ecmsim scenes generate --out DIR`)")
    out = getattr(args, "out", None)
    if out is not None and out.exists() and not out.is_dir():
        raise SystemExit(f"--out {out} is a file: give a folder")
    record = getattr(args, "record", None)
    if record is not None and not record.parent.is_dir():
        raise SystemExit(f"--record {record}: no folder {record.parent}: make it first")


def check_settings(cfg: Config) -> None:
    """The settings ``train`` would refuse only after connecting (a wrong choice, rounds, the
    prior), refused now, as one line."""
    try:
        check_config(cfg)
    except ValueError as e:
        hint = (
            " (fix it with --algo)"
            if e.args and str(e.args[0]).startswith("algo=")
            else " (fix it with --set PATH=VALUE)"
        )
        raise SystemExit(f"{e}{hint}") from None
    try:
        if cfg.prior:
            load_prior(cfg)
    except ValueError as e:
        raise SystemExit(str(e)) from None


def check_split(client: Client, split: str) -> None:
    """Refuses a split the server does not have (or has no scenes in), naming those it has."""
    valid = [name for name, scenes in client.info()["splits"].items() if scenes]
    if split not in valid:
        raise SystemExit(
            f"--split {split}: no such split on the server (or no scenes in it); give one of {', '.join(valid)}"
        )
