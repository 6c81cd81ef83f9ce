"""``illc``: train, evaluate and run the paper's experiments.

illc train --algo {bc,gail,illc,closed-loop} --preset {cpu,paper,tiny} (--server ENDPOINT | --scenes DIR) --out RUN
illc eval --run RUN --split test --episodes 50 (--server ENDPOINT | --scenes DIR)
illc eval --baseline {expert,random,servo} ...
illc experiment {compare,ablation} --preset cpu (--server ENDPOINT | --scenes DIR) --out DIR
illc summarize "BC=RUN0/eval-test-prior,RUN1/eval-test-prior" "ILLC=RUN0/eval-test,RUN1/eval-test"
"""

from __future__ import annotations

import argparse
import contextlib
import json
import re
import sys
import tempfile
import time
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import torch

from ..client import Client, ECMSimError, NoServerError, discover
from ..server import ServerProcess
from ..servo import servo_policy
from .adversarial import Transitions
from .evaluate import (
    RUNS_HEADER,
    TABLE_HEADER,
    evaluate,
    expert_policy,
    goal_head_policy,
    markdown_row,
    net_policy,
    random_policy_factory,
    runs_row,
    write_eval,
)
from .presets import PRESETS, REMOVED_AT, REMOVED_FIELDS, Config, preset
from .progress import log_line, plain_output
from .train import check_config, load_policy, load_prior, make_discriminator, train


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line that says where the help is (argparse's own
    prints the whole usage first)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: {message} (see `{self.prog} --help`)\n")


def _endpoint(value: str) -> str:
    """``--server``: a Zenoh endpoint, ``PROTOCOL/ADDRESS``."""
    if not re.fullmatch(r"[a-z][a-z0-9-]*/\S+", value):
        raise argparse.ArgumentTypeError(
            f"{value!r} is not an endpoint: give PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447"
        )
    return value


def _positive(value: str) -> int:
    """A count of at least 1."""
    try:
        n = int(value)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"{value!r}: give a whole number ≥ 1")
    return n


def _live_servers(endpoint: str) -> list[dict]:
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
        found = _live_servers(args.server) if found is None else found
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
                raise ECMSimError(f"{e}: {_serve_error(log)}") from e
            with server, Client(server.endpoint, timeout=120.0) as c:
                yield c
    else:
        raise SystemExit("give --server ENDPOINT or --scenes DIR")


def _serve_error(log: Path) -> str:
    """What ``ecmsim serve`` said as it failed, on one line: its error and first cause (anyhow's
    ``Error: …`` and ``Caused by:``), without the backtrace."""
    text = log.read_text(errors="replace").split("Stack backtrace:")[0]
    lines = [x.strip() for x in text.splitlines() if x.strip()]
    start = next((i for i, x in enumerate(lines) if x.startswith("Error:")), None)
    if start is None:
        return lines[-1] if lines else "(it said nothing)"
    causes = [re.sub(r"^\d+:\s*", "", x) for x in lines[start + 1 :] if x != "Caused by:"]
    return ": ".join([lines[start].removeprefix("Error:").strip(), *causes[:1]])


def _server_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--server", type=_endpoint, help="endpoint of a running ecmsim server")
    p.add_argument("--scenes", help="scene set: start a server on it for this command")
    p.add_argument("--renderer", default="auto", help="renderer of a server started here")


def _overrides(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int)
    p.add_argument("--iterations", type=int)
    p.add_argument("--max-minutes", type=float)
    p.add_argument("--bc-epochs", type=int)
    p.add_argument("--spta-rate", type=int)
    p.add_argument("--num-envs", type=_positive)
    p.add_argument("--no-depth", action="store_true", help='RGB only (the "w/o depth" ablation)')
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override any config field (illc/presets.py), e.g. --set pool=spatial --set bc_mirror=true",
    )


def _config(args) -> Config:
    cfg = preset(
        args.preset,
        seed=args.seed,
        iterations=args.iterations,
        max_minutes=args.max_minutes,
        bc_epochs=args.bc_epochs,
        spta_rate=args.spta_rate,
        num_envs=args.num_envs,
    )
    if args.spta_rate is not None:
        # `--spta-rate N` is this run's offline rate whatever it trains, closed-loop's too.
        cfg = replace(cfg, closed_loop_offline_spta=-1)
    if getattr(args, "algo", None):
        cfg = replace(cfg, algo=args.algo)
    if getattr(args, "prior", None):
        cfg = replace(cfg, prior=str(args.prior))
    if args.no_depth:
        cfg = replace(cfg, use_depth=False)
    return apply_sets(cfg, args.set)


def apply_sets(cfg: Config, sets: list[str]) -> Config:
    """``FIELD=VALUE`` overrides, each VALUE parsed as JSON (bare words stay strings)."""
    known = {f.name for f in fields(Config)}
    changes = {}
    for item in sets:
        key, sep, raw = item.partition("=")
        if sep and key in REMOVED_FIELDS:
            raise SystemExit(f"--set {item!r}: {key} was removed ({REMOVED_AT}); fields: {', '.join(sorted(known))}")
        if not sep or key not in known:
            raise SystemExit(f"--set {item!r}: expected FIELD=VALUE with FIELD one of {', '.join(sorted(known))}")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        old = getattr(cfg, key)
        if isinstance(old, bool) != isinstance(value, bool) or (
            not isinstance(old, bool)
            and not isinstance(value, type(old))
            and not (type(old) is float and type(value) is int)
        ):
            raise SystemExit(f"--set {item!r}: {key} is a {type(old).__name__}")
        changes[key] = float(value) if type(old) is float else value
    return replace(cfg, **changes)


def _eval_run(
    client: Client,
    run: Path,
    split: str,
    episodes: int | None,
    name: str | None = None,
    file: str = "policy.pt",
    head: str = "action",
    out: Path | None = None,
    record=None,
    mirror_average: str | None = None,
) -> dict:
    net, cfg = load_policy(run, file)
    # `on` / `off` against the run's own `mirror_average`: a folder of its own when they differ.
    mirror_suffix = ""
    if mirror_average is not None and (mirror_average == "on") != net.mirror_average:
        net.mirror_average = mirror_average == "on"
        mirror_suffix = "-mirror" if net.mirror_average else "-nomirror"

    def values(r) -> np.ndarray:
        rgb = torch.as_tensor(np.array(r.rgb))
        depth = torch.as_tensor(np.array(r.depth)).unsqueeze(-1) if net.use_depth else None
        with torch.no_grad():
            return net(rgb, depth)[2].numpy()

    rewards = _disc_rewards(run, net, cfg) if record is not None else None
    result = evaluate(
        client,
        goal_head_policy(net) if head == "goal" else net_policy(net),
        split=split,
        episodes=episodes or cfg.eval_episodes,
        num_envs=cfg.eval_envs,
        width=cfg.width,
        height=cfg.height,
        depth=cfg.use_depth,
        record=record,
        values=values,
        rewards=rewards,
    )
    suffix = ("" if file == "policy.pt" else "-" + file.removesuffix(".pt")) + ("-goal-head" if head == "goal" else "")
    suffix += mirror_suffix
    write_eval(result, (out or run) / f"eval-{split}{suffix}", name or cfg.algo)
    return result


def _disc_rewards(run: Path, net, cfg: Config):
    """``rewards(before, actions, after)``: the discriminator's reward of each env's transition,
    from the run's last checkpoint (None when it has no discriminator: BC, closed-loop)."""
    ckpt = run / "checkpoint.pt"
    state = torch.load(ckpt, weights_only=False) if ckpt.exists() else {}
    if "disc" not in state:
        return None
    disc = make_discriminator(cfg)
    disc.load_state_dict(state["disc"])
    disc.eval()

    def obs(r) -> dict:
        depth = torch.as_tensor(np.array(r.depth)).unsqueeze(-1) if cfg.use_depth else None
        return {"rgb": torch.as_tensor(np.array(r.rgb)), "depth": depth}

    def rewards(before, actions, after) -> np.ndarray:
        s, s2, a = obs(before), obs(after), torch.as_tensor(actions)
        with torch.no_grad():
            log_pi = net.log_prob(s["rgb"], s["depth"], a)
            t = Transitions(s, s2, torch.as_tensor(np.array(after.terminated)), log_pi, a)
            return disc.reward(t).numpy()

    return rewards


def _eval_baseline(
    client: Client, which: str, cfg: Config, split: str, episodes: int, out: Path | None, record=None
) -> dict:
    size = (cfg.width, cfg.height)
    if which == "expert":
        policy = expert_policy
    elif which == "servo":
        # The servo reads the view rule at the size it is defined on (the default policy input).
        policy, size = servo_policy(client), (160, 128)
    else:
        policy = random_policy_factory(cfg.seed)
    result = evaluate(
        client, policy, split=split, episodes=episodes, num_envs=cfg.eval_envs, width=size[0], height=size[1],
        record=record,
    )  # fmt: skip
    if out:
        write_eval(result, out, which)
    return result


def main(argv: list[str] | None = None) -> int:
    """Entry point: ``illc`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status.

    Bad input of any kind (an argument, a server, a run folder) ends in one line on stderr that
    says what to do; output that is not a terminal carries no ANSI escape codes.
    """
    with plain_output():
        return _main(argv)


def _main(argv: list[str] | None) -> int:
    """:func:`main` inside :func:`~.progress.plain_output`."""
    p = _Parser(prog="illc", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train one algorithm")
    t.add_argument(
        "--algo",
        default="illc",
        help="bc, gail, illc: the paper's methods; closed-loop: ours (closed-loop SPTA; docs/decisions.md)",
    )
    t.add_argument("--preset", choices=list(PRESETS), default="cpu")
    t.add_argument("--out", required=True, type=Path)
    t.add_argument("--eval", action="store_true", help="evaluate on the test split afterwards")
    t.add_argument(
        "--prior",
        type=Path,
        metavar="PRIOR.pt",
        help="start from this BC prior (a bc run's prior.pt) instead of training one: ILLC's adversarial "
        "phase alone, or closed-loop's rounds",
    )
    t.add_argument(
        "--logger",
        choices=["csv", "tensorboard"],
        default="csv",
        help="csv: the CSV logs (default); tensorboard: also TensorBoard scalars in OUT/tensorboard",
    )
    t.add_argument(
        "--grace",
        type=float,
        default=120.0,
        metavar="SECONDS",
        help="with --server: how long a run waits for a server that went away (restarted, or its "
        "envs' new home) before it ends (default 120)",
    )
    _server_args(t)
    _overrides(t)
    e = sub.add_parser("eval", help="evaluate a run (or a baseline) on a split")
    e.add_argument(
        "--record",
        type=Path,
        metavar="FILE.rrd",
        help="a rerun recording of the first episodes of each scene: camera, RGB-D, action, reward, errors, value",
    )
    e.add_argument("--record-episodes", type=_positive, default=2, help="episodes per scene in --record (default 2)")
    e.add_argument("--run", type=Path)
    e.add_argument(
        "--no-prior",
        action="store_true",
        help="do not evaluate the run's BC prior beside it (for instance when it came from another run)",
    )
    e.add_argument(
        "--weights",
        default="policy.pt",
        metavar="FILE",
        help="which of the run's weights to evaluate (default policy.pt; e.g. prior.pt, prior_last.pt, "
        "policy_last.pt (the adversarial phase's last iterate), policy_roundR.pt); results go to eval-SPLIT-NAME",
    )
    e.add_argument(
        "--baseline",
        choices=["expert", "random", "servo"],
        help="servo: the image-only visual servo (RGB-D and intrinsics only), at 160x128",
    )
    e.add_argument("--preset", choices=list(PRESETS), default="cpu", help="image size of a baseline")
    e.add_argument("--split", default="test")
    e.add_argument("--episodes", type=_positive, default=50)
    e.add_argument(
        "--out",
        type=Path,
        help="a baseline: the folder of its eval.json/eval.md; a run: where its eval-SPLIT folders go (default: RUN)",
    )
    e.add_argument(
        "--mirror-average",
        choices=["on", "off"],
        help="on: act with the mean of each action and the mirrored view's, mirrored back (the config's "
        "mirror_average); off: with the network's own action. Default: as the run's config says. Where "
        "this differs from the run's config, results go to eval-SPLIT[-NAME]-mirror or -nomirror",
    )
    e.add_argument(
        "--head",
        choices=["action", "goal"],
        default="action",
        help="act with the policy (action) or step towards the goal head's prediction (goal: a probe)",
    )
    _server_args(e)
    f = sub.add_parser("plots", help="learning curves, trajectories, frame strips, t-SNE, value frames of a run")
    f.add_argument("--run", required=True, type=Path)
    f.add_argument("--scene", help="test scene for the trajectories (default: the first)")
    f.add_argument("--out", type=Path, help="default: RUN/figures")
    _server_args(f)
    x = sub.add_parser("experiment", help="the paper's Table II (compare) or Table III (ablation)")
    x.add_argument("which", choices=["compare", "ablation"])
    x.add_argument("--preset", choices=list(PRESETS), default="cpu")
    x.add_argument("--out", required=True, type=Path)
    x.add_argument("--episodes", type=_positive)
    _server_args(x)
    _overrides(x)
    m = sub.add_parser("summarize", help="mean ± std across runs (seeds) of evaluations already made")
    m.add_argument("rows", nargs="+", metavar="NAME=EVAL[,EVAL...]", help="EVAL: an eval.json or its folder")
    m.add_argument(
        "--compare",
        action="append",
        default=[],
        metavar="A:B",
        help="rows A and B paired by seed (their runs in the same order): A − B with a 95%% CI by a "
        "bootstrap over seeds, then scenes, and P(A > B) (rliable)",
    )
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
    args = p.parse_args(argv)
    try:
        return _command(args)
    except SystemExit as e:
        # Each refusal names the command it ends, like argparse's own.
        if isinstance(e.code, str) and not e.code.startswith("illc "):
            raise SystemExit(f"illc {args.command}: {e.code}") from None
        raise


def _command(args) -> int:
    """Runs the parsed command; bad input is a one-line ``SystemExit`` or a 1 after one line."""
    if args.command == "summarize":
        print(summarize_runs(args.rows, args.compare))
        return 0
    if args.command == "view":
        return _view(args)
    run = getattr(args, "run", None)
    weights = getattr(args, "weights", "policy.pt")
    if args.command == "eval" and run is not None and weights != "policy.pt" and not (run / weights).is_file():
        held = ", ".join(sorted(f.name for f in run.glob("*.pt") if f.name != "checkpoint.pt")) or "none"
        print(f"illc eval: {run} holds no {weights}; give --weights one of its weights ({held})", file=sys.stderr)
        return 1
    if args.command in ("eval", "plots") and run is not None and not (run / "policy.pt").is_file():
        print(f"illc {args.command}: {run} holds no trained policy (no policy.pt): train it first with "
              f"`illc train --out {run}`", file=sys.stderr)  # fmt: skip
        return 1
    if args.command == "eval" and not (run or args.baseline):
        raise SystemExit("give --run RUN or --baseline expert|random|servo")
    _check_paths(args)
    if args.command in ("train", "experiment"):
        _check_config(_config(args))
    torch.set_num_threads(max(1, torch.get_num_threads()))
    # Looked up once: the client's namespace and, for training, the pool both come from it.
    found = _live_servers(args.server) if args.server else []
    try:
        return _run(args, found)
    except Exception as raised:
        # A protocol error may arrive wrapped (a collector re-raises what its env raised).
        e = raised
        while e is not None and not isinstance(e, ECMSimError):
            e = e.__cause__ or e.__context__
        if e is None:
            raise
        print(f"illc {args.command}: {_one_line(args, e, found)}", file=sys.stderr)
        return 1


def _one_line(args, e: ECMSimError, found: list[dict]) -> str:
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


def _check_paths(args) -> None:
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


def _check_config(cfg: Config) -> None:
    """The settings ``train`` would refuse only after connecting (a wrong choice, rounds, the
    prior), refused now, as one line."""
    try:
        check_config(cfg)
    except ValueError as e:
        hint = (
            " (fix it with --algo)"
            if e.args and str(e.args[0]).startswith("algo=")
            else " (fix it with --set FIELD=VALUE)"
        )
        raise SystemExit(f"{e}{hint}") from None
    try:
        if cfg.prior:
            load_prior(cfg)
    except ValueError as e:
        raise SystemExit(str(e)) from None


def _check_split(client: Client, split: str) -> None:
    """Refuses a split the server does not have (or has no scenes in), naming those it has."""
    valid = [name for name, scenes in client.info()["splits"].items() if scenes]
    if split not in valid:
        raise SystemExit(
            f"--split {split}: no such split on the server (or no scenes in it); give one of {', '.join(valid)}"
        )


def _view(args) -> int:
    """``illc view``: a scene's recording, saved or served; bad input is one line."""
    from ..viewer import ViewerError, open_recording, record_scene, web_url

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


def _recorder(args):
    """The rerun recorder ``illc eval --record`` asks for, or None."""
    if not getattr(args, "record", None):
        return None
    from ..viewer import EpisodeRecorder, open_recording

    return EpisodeRecorder(open_recording(args.record.stem, args.record, None), args.record_episodes)


def _run(args, found: list[dict]) -> int:
    """Runs a command that needs a server (``found``: the live servers behind ``--server``)."""
    with connect(args, found) as client:
        if args.command == "train":
            cfg = _config(args)
            # Rollouts over every server behind --server that hosts the training scenes; with one,
            # the pool is what lets a run wait for it to come back.
            hosting = [s for s in found if s["info"]["splits"].get("train")]
            pool = args.server if hosting else None
            if len(hosting) > 1:
                log_line(f"{len(hosting)} servers host the training scenes: the rollouts use them all")
            if pool:
                log_line(f"a server that goes away is waited for up to {args.grace:.0f} s (--grace)")
            train(cfg, client, args.out, pool=pool, grace=args.grace if pool else 0.0, logger=args.logger)
            log_line(f"trained {cfg.algo} into {args.out}")
            if args.eval:
                r = _eval_run(client, args.out, "test", cfg.eval_episodes)
                print(TABLE_HEADER)
                print(markdown_row(cfg.algo, r))
        elif args.command == "eval":
            _check_split(client, args.split)
            record = _recorder(args)
            if args.run:
                r = _eval_run(
                    client, args.run, args.split, args.episodes, file=args.weights, head=args.head, out=args.out,
                    record=record, mirror_average=args.mirror_average,
                )  # fmt: skip
                algo = load_policy(args.run, args.weights)[1].algo
                name = algo + (" (goal head)" if args.head == "goal" else "")
                # The BC prior of an ILLC run is evaluated beside it (a BC run's prior is its
                # policy), and so is the prior its closed-loop rounds refined.
                beside = args.weights == "policy.pt" and not args.no_prior
                for file, label in (("prior.pt", "BC (prior)"),):
                    if (args.run / file).exists() and algo != "bc" and beside:
                        _eval_run(
                            client, args.run, args.split, args.episodes, label, file, args.head, args.out,
                            mirror_average=args.mirror_average,
                        )  # fmt: skip
            else:  # a baseline (checked before connecting)
                r = _eval_baseline(
                    client, args.baseline, preset(args.preset), args.split, args.episodes, args.out, record
                )
                name = args.baseline
            if record is not None:
                record.close()
                log_line(f"recorded {len(record.logged)} episodes into {args.record}")
            print(json.dumps(r["summary"], indent=2))
            print(TABLE_HEADER)
            print(markdown_row(name, r))
        elif args.command == "plots":
            from .figures import learning_curves, trajectories, tsne

            info = client.info()
            test = info["splits"].get("test") or []
            names = [s["name"] for s in info["scenes"]]
            if not test:
                raise SystemExit("the server has no test split (the figures draw its scenes): serve a set with one")
            if args.scene and args.scene not in names:
                raise SystemExit(f"--scene {args.scene}: no such scene on the server; give one of {', '.join(test)}")
            net, cfg = load_policy(args.run)
            out = args.out or args.run / "figures"
            out.mkdir(parents=True, exist_ok=True)
            paths = [learning_curves(args.run, out)]
            paths += trajectories(client, net, cfg, out, args.scene or test[0])
            paths.append(tsne(client, net, cfg, out, test[:5]))
            for p in paths:
                print(p)
        else:
            experiment(args, client)
    return 0


def summarize_runs(rows: list[str], compare: list[str] | None = None) -> str:
    """The across-runs table of ``NAME=EVAL[,EVAL...]`` rows (``illc summarize``), then, for each
    ``A:B`` of ``compare``, a table of paired differences (``illc.stats``)."""
    lines = [RUNS_HEADER]
    by_name: dict[str, list[dict]] = {}
    for row in rows:
        name, sep, paths = row.partition("=")
        if not sep or not name or not paths:
            raise SystemExit(f"{row!r}: expected NAME=EVAL[,EVAL...]")
        results = []
        for path in map(Path, paths.split(",")):
            file = path / "eval.json" if path.is_dir() else path
            try:
                results.append(json.loads(file.read_text()))
            except (OSError, json.JSONDecodeError) as e:
                raise SystemExit(f"{row!r}: cannot read {file}: {e}") from e
        lines.append(runs_row(name, results))
        by_name[name] = results
    if compare:
        from .stats import paired_difference, probability_of_improvement

        lines += ["", COMPARE_HEADER]
        for pair in compare:
            a, sep, b = pair.partition(":")
            if not sep or a not in by_name or b not in by_name:
                raise SystemExit(f"--compare {pair!r}: expected A:B with A and B row names ({', '.join(by_name)})")
            try:
                diff = paired_difference(by_name[a], by_name[b])
                poi = probability_of_improvement(by_name[a], by_name[b])
            except ValueError as e:
                raise SystemExit(f"--compare {pair!r}: {e}") from e
            lines.append(f"| {a} − {b} | {len(by_name[a])} | {diff} | {poi} |")
    return "\n".join(lines)


COMPARE_HEADER = (
    "| paired by seed | runs | SR difference (points) [95 % CI] | P(improvement) [95 % CI] |\n|---|---|---|---|"
)


def experiment(args, client: Client) -> None:
    """Trains and evaluates the rows of Table II or III; writes ``<out>/table.md`` and ``.json``."""
    base = _config(args)
    episodes = args.episodes or base.eval_episodes
    if args.which == "compare":
        rows = [
            ("Expert", None),
            ("Random", None),
            ("BC", replace(base, algo="bc")),
            ("GAIL", replace(base, algo="gail")),
        ]
        rows.append(("ILLC", replace(base, algo="illc")))
        rows.append(("Closed-loop SPTA (ours)", replace(base, algo="closed-loop")))
    else:
        rows = [
            # The paper's Table III, of the paper's ILLC (SPTA@32x offline).
            ("ILLC", replace(base, algo="illc")),
            ("SPTA@8x", replace(base, algo="illc", spta_rate=8)),
            ("w/o SPTA", replace(base, algo="illc", spta_rate=0)),
            ("w/o prior policy", replace(base, algo="illc", bc_epochs=0)),
            ("w/o depth", replace(base, algo="illc", use_depth=False)),
        ]
    results = {}
    lines = [TABLE_HEADER]
    for name, cfg in rows:
        slug = name.lower().replace(" ", "-").replace("/", "").replace("(", "").replace(")", "").replace("@", "")
        if cfg is None:
            r = _eval_baseline(client, name.lower(), base, "test", episodes, args.out / slug)
        else:
            run = args.out / slug
            if not (run / "policy.pt").exists():
                train(cfg, client, run)
            r = _eval_run(client, run, "test", episodes, name)
        results[name] = r["summary"]
        lines.append(markdown_row(name, r))
        log_line(lines[-1])
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "table.md").write_text("\n".join(lines) + "\n")
    (args.out / "table.json").write_text(json.dumps(results, indent=2))
    print("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
