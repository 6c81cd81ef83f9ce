r"""Our learner (``illc train``) on the referee's task, written as the referee writes its runs, so
that ``compare.py`` sets them side by side. Runs in agents-py's venv, not the referee's.

    .venv/bin/python bench/imitation/ours.py --algo airl --seed 0 \\
        --server tcp/127.0.0.1:7452 --out out/referee/ecmsim-airl-s0 [--set ppo.lr=3e-4]
    # image mode: the cpu preset (Table II's BC, GAIL and ILLC), trained here or an existing run scored
    .venv/bin/python bench/imitation/ours.py --observation images --algo airl --seed 0 \\
        --server tcp/127.0.0.1:7452 --out out/referee/ecmsim-images-airl-s0 [--from-run out/v2/illc-s0]

* ``bc``: our BC (``illc train --algo bc``) with the ``state`` preset: the referee's
  demonstrations (the expert's raw paths of the first 4 training scenes), BC epochs, rollout
  buffer and frame budget, and the cpu preset's learner otherwise.
* ``gail``: ``--algo gail`` (PPO against our GAIL discriminator, from random weights).
* ``airl``: ``--algo illc`` (the BC prior, then PPO against our AIRL).

In image mode the preset is ``cpu`` (80×64 RGB-D, SPTA@32x of every training scene, 10 BC epochs,
10 iterations of 32 envs × 32 steps), the protocol the referee's image runs copy.

The final policy is the phase's last iterate (``policy_last.pt``), as the referee's is its last
round: the guard's choice (``policy.pt``) reads the same ``val`` split that this comparison
reports, so it is not what is scored.
``--set`` changes a config field; a run with any is a method of its own (``variant``).
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path

import numpy as np

from ecmsim_agents import Client
from ecmsim_agents.illc.commands.common import apply_sets
from ecmsim_agents.illc.evaluate import evaluate, net_policy
from ecmsim_agents.illc.presets import preset
from ecmsim_agents.illc.train import load_policy, train
from states import demo_pages

ALGOS = {"bc": "bc", "gail": "gail", "airl": "illc"}
"""The referee's names and ours."""


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    arg = p.add_argument
    arg("--algo", choices=tuple(ALGOS), required=True)
    arg("--seed", type=int, default=0, help="the run's seed (torch, the env group, the demonstrations)")
    arg("--server", default="tcp/127.0.0.1:7452", help="a running `ecmsim serve` endpoint")
    arg("--out", type=Path, required=True)
    arg("--set", action="append", default=[], metavar="FIELD=VALUE", help="a config field, as illc train's")
    arg("--observation", choices=("state", "images"), default="state",
        help="state: the `state` preset; images: the `cpu` preset")  # fmt: skip
    arg("--from-run", type=Path, help="score this finished run of the same algorithm and seed instead of training one")
    arg("--val-episodes", type=int, default=20, help="episodes per val scene (the referee's 20)")
    arg("--score-train", type=int, default=0, metavar="EPISODES",
        help="also score each policy on `train`, EPISODES a scene (0: not), as the referee does")  # fmt: skip
    return p.parse_args(argv)


def score(client: Client, run: Path, file: str, episodes: int, split: str = "val") -> dict:
    """``split``'s evaluation of a run's weights ``file``, from the referee's canonical starts (a
    state run on a state group, an image run at its own size)."""
    net, cfg = load_policy(run, file)
    return evaluate(
        client, net_policy(net), split=split, episodes=episodes, observation=cfg.net.observation, show=False,
        width=cfg.net.width, height=cfg.net.height, depth=cfg.net.use_depth,
    )  # fmt: skip


def demo_counts(client: Client, scenes: list[str], rate: int, seed: int) -> tuple[int, int]:
    """How many demonstrations and transitions the server's ``demos`` holds for these scenes
    (poses only: nothing rendered)."""
    pages = list(demo_pages(client, count=256, scenes=scenes, rate=rate, seed=seed))
    demos = [d for page in pages for d in page["demos"]]
    return len(demos), sum(len(d["actions"]) for d in demos)


def checked_run(run: Path, algo: str, seed: int, images: bool) -> Path:
    """``--from-run``: a finished run of ``algo`` (ours) and ``seed``, in the observation mode asked
    for; a SystemExit names what differs."""
    if not (run / "policy.pt").is_file():
        raise SystemExit(f"--from-run {run}: not a finished run (no policy.pt)")
    cfg = load_policy(run)[1]
    want = "images" if images else "state"
    if (cfg.algo, cfg.seed, cfg.net.observation) != (algo, seed, want):
        kind = {"state": "a state run", "images": "an image run"}
        raise SystemExit(
            f"--from-run {run}: {kind[cfg.net.observation]} of {cfg.algo}, seed {cfg.seed}; this comparison needs "
            f"{kind[want]} of {algo}, seed {seed}"
        )
    return run


def second_half(log: Path) -> dict:
    """D's mean on expert and policy samples over the second half of the iterations (log.csv)."""
    rows = list(csv.DictReader(log.open()))
    half = rows[len(rows) // 2 :]
    if not half:
        return {}
    return {
        "iterations": len(rows),
        "d_expert_second_half": float(np.mean([float(r["d_expert"]) for r in half])),
        "d_policy_second_half": float(np.mean([float(r["d_policy"]) for r in half])),
    }


def curve(log: Path, frames_per_iteration: int) -> list[dict]:
    """The validation SR the run logged (``val.every`` iterations apart; a record, not a choice)."""
    return [
        {"round": int(r["iteration"]), "frames": int(r["iteration"]) * frames_per_iteration,
         "success_rate": float(r["val_sr"])}
        for r in csv.DictReader(log.open())
        if r.get("val_sr")
    ]  # fmt: skip


def main(argv=None) -> None:
    args = parse_args(argv)
    if args.from_run and args.set:
        raise SystemExit("--from-run scores a finished run as it is: --set would train another one")
    args.out.mkdir(parents=True, exist_ok=True)
    images = args.observation == "images"
    base = preset("cpu" if images else "state")
    cfg = apply_sets(base.updated({"algo": ALGOS[args.algo], "seed": args.seed}), args.set)
    started = time.perf_counter()
    with Client(args.server, timeout=60.0) as client:
        if args.from_run:
            run = checked_run(args.from_run, ALGOS[args.algo], args.seed, images)
            cfg = load_policy(run)[1]
        else:
            run = args.out / "run"
            train(cfg, client, run)
        names = client.info()["splits"]["train"]
        names = names[: cfg.bc.demo_scenes] if cfg.bc.demo_scenes else names
        trajectories, transitions = demo_counts(client, names, cfg.bc.spta_rate, cfg.seed)
        val, fit = {}, {}
        files = {"final": "prior.pt" if args.algo == "bc" else "policy_last.pt"}
        if args.algo != "gail":
            files = {"prior": "prior.pt", **files}
        for which, file in files.items():
            val[which] = score(client, run, file, args.val_episodes)
            if args.score_train:
                fit[which] = score(client, run, file, args.score_train, "train")
    per_iteration = cfg.rollout.num_envs * cfg.rollout.steps
    adversarial = args.algo != "bc"
    result = {
        "impl": "ecmsim",
        "algo": args.algo,
        "seed": args.seed,
        "demos": {
            "scenes": cfg.bc.demo_scenes,
            "rate": cfg.bc.spta_rate,
            "seed": cfg.seed,
            "trajectories": trajectories,
            "transitions": transitions,
        },  # fmt: skip
        "frames": cfg.adversarial.iterations * per_iteration if adversarial else 0,
        "bc_epochs": cfg.bc.epochs if args.algo != "gail" else 0,
        "observation": cfg.net.observation,
        "image_size": [cfg.net.width, cfg.net.height] if images else None,
        "variant": ",".join(args.set),
        "val": {k: {"summary": v["summary"], "episodes": v["episodes"]} for k, v in val.items()},
        "train": {k: {"summary": v["summary"], "episodes": v["episodes"]} for k, v in fit.items()},
        "curve": curve(run / "log.csv", per_iteration) if adversarial else [],
        "discriminator": second_half(run / "log.csv") if adversarial else {},
        "minutes": (time.perf_counter() - started) / 60,
    }
    (args.out / "result.json").write_text(json.dumps(result, indent=2))
    sr = {k: round(v["summary"]["success_rate"]["mean"], 2) for k, v in val.items()}
    train_sr = {k: round(v["summary"]["success_rate"]["mean"], 2) for k, v in fit.items()}
    print(json.dumps({"impl": "ecmsim", "algo": args.algo, "seed": args.seed, "val_success_rate": sr,
                      "train_success_rate": train_sr}))  # fmt: skip


if __name__ == "__main__":
    main()
