"""``illc eval``: a run's weights, or a baseline, on a split of the server's scenes."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from ...client import Client
from ...servo import servo_policy
from ..adversarial import Transitions
from ..ensemble import EnsembleNet
from ..ensemble import name as ensemble_name
from ..evaluate import (
    TABLE_HEADER,
    evaluate,
    expert_policy,
    goal_head_policy,
    markdown_row,
    net_policy,
    random_policy_factory,
    result_obs,
    write_eval,
)
from ..presets import PRESETS, Config, preset
from ..progress import log_line
from ..run import read_file
from ..train import load_policy, make_discriminator
from .common import check_split, positive, server_args


def add_parser(sub) -> argparse.ArgumentParser:
    """The ``eval`` subcommand's arguments."""
    e = sub.add_parser("eval", help="evaluate a run (or a baseline) on a split")
    e.add_argument(
        "--record",
        type=Path,
        metavar="FILE.rrd",
        help="a rerun recording of the first episodes of each scene: camera, RGB-D, action, reward, errors, value",
    )
    e.add_argument("--record-episodes", type=positive, default=2, help="episodes per scene in --record (default 2)")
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
    e.add_argument("--episodes", type=positive, default=50)
    e.add_argument(
        "--out",
        type=Path,
        help="a baseline: the folder of its eval.json/eval.md; a run: where its eval-SPLIT folders go (default: RUN)",
    )
    e.add_argument(
        "--mirror-average",
        choices=["on", "off"],
        help="on: act with the mean of each action and the mirrored view's, mirrored back (the config's "
        "eval.mirror_average); off: with the network's own action. Default: as the run's config says. Where "
        "this differs from the run's config, results go to eval-SPLIT[-NAME]-mirror or -nomirror",
    )
    e.add_argument(
        "--head",
        choices=["action", "goal"],
        default="action",
        help="act with the policy (action) or step towards the goal head's prediction (goal: a probe)",
    )
    server_args(e)
    return e


def check(args) -> int | None:
    """Refuses, before a server is contacted, a run without the weights asked for, and an eval of
    neither a run nor a baseline."""
    run, weights = args.run, args.weights
    if run is not None and weights != "policy.pt" and not (run / weights).is_file():
        held = ", ".join(sorted(f.name for f in run.glob("*.pt") if f.name != "checkpoint.pt")) or "none"
        print(f"illc eval: {run} holds no {weights}; give --weights one of its weights ({held})", file=sys.stderr)
        return 1
    if run is not None and not (run / "policy.pt").is_file():
        print(f"illc eval: {run} holds no trained policy (no policy.pt): train it first with "
              f"`illc train --out {run}`", file=sys.stderr)  # fmt: skip
        return 1
    if not (run or args.baseline):
        raise SystemExit("give --run RUN or --baseline expert|random|servo")
    if run is not None and args.head == "goal":
        net, cfg = load_policy(run, weights)
        if net.goal is None:
            why = "an ensemble" if isinstance(net, EnsembleNet) else "trained with bc.goal_coef=0"
            print(f"illc eval: {run / weights} has no goal head ({why}): use --head action", file=sys.stderr)
            return 1
    return None


def run(args, client: Client, found: list[dict]) -> int:
    """Evaluates ``--run`` (and its BC prior beside it) or ``--baseline``; prints the summary and
    the table row."""
    check_split(client, args.split)
    record = recorder(args)
    if args.run:
        r = eval_run(
            client, args.run, args.split, args.episodes, file=args.weights, head=args.head, out=args.out,
            record=record, mirror_average=args.mirror_average,
        )  # fmt: skip
        net, cfg = load_policy(args.run, args.weights)
        algo = cfg.algo
        name = policy_name(net, cfg) + (" (goal head)" if args.head == "goal" else "")
        # The BC prior of an ILLC run is evaluated beside it (a BC run's prior is its
        # policy), and so is the prior its closed-loop rounds refined.
        beside = args.weights == "policy.pt" and not args.no_prior
        for file, label in (("prior.pt", "BC (prior)"),):
            if (args.run / file).exists() and algo != "bc" and beside:
                eval_run(
                    client, args.run, args.split, args.episodes, label, file, args.head, args.out,
                    mirror_average=args.mirror_average,
                )  # fmt: skip
    else:  # a baseline (checked before connecting)
        r = eval_baseline(client, args.baseline, preset(args.preset), args.split, args.episodes, args.out, record)
        name = args.baseline
    if record is not None:
        record.close()
        log_line(f"recorded {len(record.logged)} episodes into {args.record}")
    print(json.dumps(r["summary"], indent=2))
    print(TABLE_HEADER)
    print(markdown_row(name, r))
    return 0


def eval_run(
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
    """Evaluates the weights ``file`` of ``run`` on ``split`` and writes ``eval-SPLIT[-NAME]``
    into ``out`` (default: the run): ``head`` acts with the policy or its goal head, ``record`` a
    rerun recorder, ``mirror_average`` ``on``/``off`` against the run's own setting."""
    net, cfg = load_policy(run, file)
    # `on` / `off` against the run's own `mirror_average`: a folder of its own when they differ.
    mirror_suffix = ""
    if mirror_average is not None and (mirror_average == "on") != net.mirror_average:
        net.mirror_average = mirror_average == "on"
        mirror_suffix = "-mirror" if net.mirror_average else "-nomirror"

    def values(r) -> np.ndarray:
        with torch.no_grad():
            return net(result_obs(r, net))[2].numpy()

    rewards = disc_rewards(run, net, cfg) if record is not None else None
    result = evaluate(
        client,
        goal_head_policy(net) if head == "goal" else net_policy(net),
        split=split,
        episodes=episodes or cfg.eval.episodes,
        num_envs=cfg.eval.envs,
        width=cfg.net.width,
        height=cfg.net.height,
        depth=cfg.net.use_depth,
        observation=cfg.net.observation,
        record=record,
        values=values,
        rewards=rewards,
    )
    suffix = ("" if file == "policy.pt" else "-" + file.removesuffix(".pt")) + ("-goal-head" if head == "goal" else "")
    suffix += mirror_suffix
    write_eval(result, (out or run) / f"eval-{split}{suffix}", name or policy_name(net, cfg))
    return result


def policy_name(net, cfg: Config) -> str:
    """The row name of evaluated weights: the run's method, ``METHOD ×K`` for an ensemble."""
    return ensemble_name(cfg.algo, len(net.members)) if isinstance(net, EnsembleNet) else cfg.algo


def disc_rewards(run: Path, net, cfg: Config):
    """``rewards(before, actions, after)``: the discriminator's reward of each env's transition,
    from the run's last checkpoint (None when it has no discriminator: BC, closed-loop)."""
    ckpt = run / "checkpoint.pt"
    state = read_file(ckpt) if ckpt.exists() else {}
    if "disc" not in state:
        return None
    disc = make_discriminator(cfg)
    disc.load_state_dict(state["disc"])
    disc.eval()

    def rewards(before, actions, after) -> np.ndarray:
        s, s2, a = result_obs(before, net), result_obs(after, net), torch.as_tensor(actions)
        with torch.no_grad():
            log_pi = net.log_prob(s, a)
            t = Transitions(s, s2, torch.as_tensor(np.array(after.terminated)), log_pi, a)
            return disc.reward(t).numpy()

    return rewards


def eval_baseline(
    client: Client, which: str, cfg: Config, split: str, episodes: int, out: Path | None, record=None
) -> dict:
    """Evaluates the ``expert``, ``random`` or ``servo`` baseline on ``split`` (into ``out``)."""
    size = (cfg.net.width, cfg.net.height)
    if which == "expert":
        policy = expert_policy
    elif which == "servo":
        # The servo reads the view rule at the size it is defined on (the default policy input).
        policy, size = servo_policy(client), (160, 128)
    else:
        policy = random_policy_factory(cfg.seed)
    result = evaluate(
        client, policy, split=split, episodes=episodes, num_envs=cfg.eval.envs, width=size[0], height=size[1],
        record=record,
    )  # fmt: skip
    if out:
        write_eval(result, out, which)
    return result


def recorder(args):
    """The rerun recorder ``illc eval --record`` asks for, or None."""
    if not getattr(args, "record", None):
        return None
    from ...viewer import EpisodeRecorder, open_recording

    return EpisodeRecorder(open_recording(args.record.stem, args.record, None), args.record_episodes)
