r"""Trains the `imitation` library's BC, GAIL or AIRL on ECMSim's state groups (or its images) and
scores it with agents-py's evaluation on ``val``: the referee that our own BC, GAIL and AIRL are
set beside.

    bench/imitation/.venv/bin/python bench/imitation/train.py --algo airl --seed 0 \\
        --server tcp/127.0.0.1:7452 --out out/referee/imitation-airl-s0 [--demo-scenes 4 --rate 0]
    # image mode at the cpu preset's size, demonstrations and budget (Table II's):
    ... --observation images --demo-scenes 0 --rate 32 --bc-epochs 10 --envs 32 --n-steps 32 --frames 10240

* ``bc``: imitation's BC on the demonstrations (SB3's MLP actor-critic policy, NLL loss; in
  image mode SB3's CNN policy, NatureCNN over the RGB-D image).
* ``gail``: SB3 PPO against imitation's GAIL (``BasicRewardNet`` over state and action,
  normalized), from random weights, as the paper's GAIL baseline. In image mode imitation's
  ``CnnRewardNet`` over the state and the next state: it takes discrete actions only, so the
  action enters through what it does to the view.
* ``airl``: the paper's order: the BC prior as ``bc`` trains it (same seed, same epochs), then
  SB3 PPO against imitation's AIRL (``BasicShapedRewardNet``, γ-shaped), starting from that prior.
  The prior's own ``val`` score is in the result, so that AIRL − prior is paired within a run. In
  image mode a ``ShapedRewardNet`` of a ``CnnRewardNet`` over the state and a
  ``BasicPotentialCNN``: r(s) + γ·h(s′) − h(s), the paper's (and our) state-only form.

``result.json`` holds what the comparison (``compare.py``) checks before it pairs two runs: the
implementation, the algorithm, the seed, the demonstrations, the frame budget, and the ``val``
evaluations (``illc eval``'s ``eval.json`` layout), with the discriminator's accuracy on expert and
policy samples over the second half of training.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path

import numpy as np
import torch

from ecmsim_sb3 import OBSERVATIONS, Client, DemoSpec, GroupVecEnv, demonstrations, evaluate_policy

ALGOS = ("bc", "gail", "airl")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    arg = p.add_argument
    arg("--algo", choices=ALGOS, required=True)
    arg("--seed", type=int, default=0, help="torch, SB3, the env group and the SPTA paths")
    arg("--server", default="tcp/127.0.0.1:7452", help="a running `ecmsim serve` endpoint")
    arg("--out", type=Path, required=True)
    arg("--demo-scenes", type=int, default=0, help="the first K training scenes (0: all)")
    arg("--rate", type=int, default=32, help="SPTA paths per scene beside the expert's (0: none)")
    arg("--frames", type=int, default=204_800, help="environment steps of the adversarial phase")
    arg("--envs", type=int, default=64, help="envs of the training group")
    arg("--n-steps", type=int, default=0, help="steps per env a round (0: 4096 / envs, the paper's buffer)")
    arg("--observation", choices=OBSERVATIONS, default="state", help="a state group's six numbers, or RGB-D images")
    arg("--width", type=int, default=80, help="image mode's width (the cpu preset's 80)")
    arg("--height", type=int, default=64, help="image mode's height (the cpu preset's 64)")
    arg("--bc-epochs", type=int, default=50)
    arg("--ppo-lr", type=float, default=3e-4, help="SB3's default; the paper's is 1e-5")
    arg("--reward-sees-action", choices=("yes", "no"), default="yes",
        help="AIRL's reward net takes the action (imitation's default) or the state alone (ours)")  # fmt: skip
    arg("--disc-batch", type=int, default=0,
        help="transitions a side in a discriminator minibatch (0: 1024 on states, 64 on images, as ours)")  # fmt: skip
    arg("--val-episodes", type=int, default=20, help="episodes per val scene")
    arg("--val-every", type=int, default=10, help="adversarial rounds between validations (the curve)")
    arg("--score-train", type=int, default=0, metavar="EPISODES",
        help="also score each policy on `train`, the scenes it learned from, EPISODES a scene (0: not): "
             "a fit that does not carry to `val` is told from one that never came")  # fmt: skip
    return p.parse_args(argv)


def make_policy_algo(venv, seed: int, lr: float, n_steps: int, images: bool = False):
    """SB3 PPO with the actor-critic that BC trains too: an MLP of two 256-unit layers (as our
    MLP) on states, SB3's CNN policy (NatureCNN, its defaults) on images."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.policies import ActorCriticCnnPolicy, ActorCriticPolicy

    policy, kwargs = (ActorCriticCnnPolicy, {}) if images else (ActorCriticPolicy, {"net_arch": [256, 256]})
    return PPO(
        policy, venv, n_steps=n_steps, batch_size=64, n_epochs=10, learning_rate=lr, gamma=0.99,
        gae_lambda=0.95, ent_coef=0.0, clip_range=0.2, seed=seed, device="cpu", policy_kwargs=kwargs,
    )  # fmt: skip


def reward_net(algo: str, venv, images: bool, sees_action: bool):
    """The discriminator's reward net (module docstring)."""
    from imitation.rewards.reward_nets import (
        BasicPotentialCNN,
        BasicRewardNet,
        BasicShapedRewardNet,
        CnnRewardNet,
        ShapedRewardNet,
    )
    from imitation.util.networks import RunningNorm

    obs, act = venv.observation_space, venv.action_space
    if not images:
        if algo == "gail":
            return BasicRewardNet(obs, act, normalize_input_layer=RunningNorm)
        return BasicShapedRewardNet(obs, act, normalize_input_layer=RunningNorm, use_action=sees_action)
    # imitation's CNNs keep the full resolution (3×3, stride 1: ≈ 100 times ours' work a sample,
    # minutes a round on 2 cores); sized instead as our r_b, h and D: two 5×5 convolutions of
    # stride 2, 16 and 32 channels.
    conv = {"hid_channels": (16, 32), "kernel_size": 5, "stride": 2, "padding": 2}
    if algo == "gail":
        return CnnRewardNet(obs, act, use_state=True, use_action=False, use_next_state=True, hwc_format=False, **conv)
    base = CnnRewardNet(obs, act, use_state=True, use_action=False, hwc_format=False, **conv)
    potential = BasicPotentialCNN(
        obs, hid_sizes=conv["hid_channels"], hwc_format=False, kernel_size=5, stride=2, padding=2
    )
    return ShapedRewardNet(base, potential, discount_factor=0.99)


def train_bc(policy, venv, trajectories, transitions: int, rng, epochs: int, out: Path):
    """Imitation's BC, fitting ``policy`` (a PPO's, so that AIRL can go on from it)."""
    from imitation.algorithms import bc
    from imitation.util import logger

    trainer = bc.BC(
        observation_space=venv.observation_space, action_space=venv.action_space, demonstrations=trajectories,
        policy=policy, rng=rng, batch_size=min(64, transitions), device="cpu",
        custom_logger=logger.configure(str(out / "bc_log"), ["csv"]),
    )  # fmt: skip
    trainer.train(n_epochs=epochs, progress_bar=False)
    return trainer.policy


def disc_means(log_dir: Path) -> dict:
    """The discriminator's mean accuracy on expert and policy samples over the second half of
    its training rounds (imitation's ``progress.csv``)."""
    rows = list(csv.DictReader((log_dir / "progress.csv").open()))
    key_e, key_g = "mean/disc/disc_acc_expert", "mean/disc/disc_acc_gen"
    rows = [r for r in rows if r.get(key_e) not in (None, "")]
    half = rows[len(rows) // 2 :]
    if not half:
        return {}
    acc_e = float(np.mean([float(r[key_e]) for r in half]))
    acc_g = float(np.mean([float(r[key_g]) for r in half]))
    return {
        "rounds": len(rows),
        "acc_expert_second_half": acc_e,
        "acc_policy_second_half": acc_g,
    }


def variant(args: argparse.Namespace) -> str:
    """The run's departures from the referee's defaults, e.g. ``ppo_lr=1e-05`` ("" = none)."""
    parts = []
    if args.algo != "bc" and args.ppo_lr != 3e-4:
        parts.append(f"ppo_lr={args.ppo_lr:g}")
    if args.algo == "airl" and args.reward_sees_action == "no" and args.observation == "state":
        parts.append("reward_sees_action=no")
    return ",".join(parts)


def check(args: argparse.Namespace) -> None:
    """Refuses, before the server is contacted, what image mode cannot do."""
    if args.observation == "images" and args.algo == "airl" and args.reward_sees_action == "yes":
        raise SystemExit(
            "--observation images: imitation's CNN reward nets take discrete actions only; "
            "give --reward-sees-action no (the reward r(s) + γ·h(s′) − h(s))"
        )
    if args.observation == "images" and min(args.width, args.height) < 36:
        raise SystemExit(f"--width/--height {args.width}x{args.height}: NatureCNN needs at least 36 x 36")


def main(argv=None) -> None:
    args = parse_args(argv)
    check(args)
    images = args.observation == "images"
    size = {"width": args.width, "height": args.height} if images else {}
    args.out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    spec = DemoSpec(args.demo_scenes, args.rate, args.seed, args.observation, args.width, args.height)
    started = time.perf_counter()
    with Client(args.server) as client:
        trajectories = demonstrations(client, spec)
        # A few raw paths hold fewer transitions than a minibatch: the minibatch is then all of them.
        transitions = int(sum(len(t.acts) for t in trajectories))
        venv = GroupVecEnv(client, args.envs, split="train", seed=args.seed, observation=args.observation, **size)
        n_steps = args.n_steps or max(1, 4096 // args.envs)
        per_round = n_steps * args.envs
        algo = make_policy_algo(venv, args.seed, args.ppo_lr, n_steps, images)

        def act(obs):
            return algo.policy.predict(obs, deterministic=True)[0]

        def score(split: str = "val") -> dict:
            episodes = args.val_episodes if split == "val" else args.score_train
            return evaluate_policy(client, act, split=split, episodes=episodes, observation=args.observation, **size)

        val, curve, fit = {}, [], {}
        if args.algo in ("bc", "airl"):
            train_bc(algo.policy, venv, trajectories, transitions, rng, args.bc_epochs, args.out)
            val["prior"] = score()
            if args.score_train:
                fit["prior"] = score("train")
        if args.algo in ("gail", "airl"):
            from imitation.algorithms.adversarial.airl import AIRL
            from imitation.algorithms.adversarial.gail import GAIL
            from imitation.util import logger

            log_dir = args.out / "adversarial_log"
            common = {
                "demonstrations": trajectories,
                "demo_batch_size": min(args.disc_batch or (64 if images else 1024), transitions),
                "gen_replay_buffer_capacity": 2 * per_round, "n_disc_updates_per_round": 16, "venv": venv,
                "gen_algo": algo, "allow_variable_horizon": True,
                "custom_logger": logger.configure(str(log_dir), ["csv"]),
            }  # fmt: skip
            net = reward_net(args.algo, venv, images, args.reward_sees_action == "yes")
            trainer = (GAIL if args.algo == "gail" else AIRL)(reward_net=net, **common)

            def validate(round_num: int) -> None:
                # The curve is a record, not a choice: the run keeps its last round whatever it shows.
                if (round_num + 1) % args.val_every == 0:
                    sr = score()["summary"]["success_rate"]["mean"]
                    curve.append({"round": round_num + 1, "frames": (round_num + 1) * per_round, "success_rate": sr})
                    (args.out / "curve.json").write_text(json.dumps(curve))

            trainer.train(args.frames, callback=validate)
            val["final"] = score()
            if args.score_train:
                fit["final"] = score("train")
            disc = disc_means(log_dir)
        else:
            val["final"] = val["prior"]
            if fit:
                fit["final"] = fit["prior"]
            disc = {}
        venv.close()
    result = {
        "impl": "imitation",
        "algo": args.algo,
        "seed": args.seed,
        "demos": {
            **spec.as_dict(),
            "trajectories": len(trajectories),
            "transitions": transitions,
        },
        "frames": args.frames if args.algo != "bc" else 0,
        "bc_epochs": args.bc_epochs if args.algo != "gail" else 0,
        "observation": args.observation,
        "image_size": [args.width, args.height] if images else None,
        # What departs from the referee's defaults: the run is a method of its own in compare.py.
        "variant": variant(args),
        "val": {k: {"summary": v["summary"], "episodes": v["episodes"]} for k, v in val.items()},
        "train": {k: {"summary": v["summary"], "episodes": v["episodes"]} for k, v in fit.items()},
        "curve": curve,
        "discriminator": disc,
        "minutes": (time.perf_counter() - started) / 60,
    }
    (args.out / "result.json").write_text(json.dumps(result, indent=2))
    sr = {k: round(v["summary"]["success_rate"]["mean"], 2) for k, v in val.items()}
    train_sr = {k: round(v["summary"]["success_rate"]["mean"], 2) for k, v in fit.items()}
    out = {"algo": args.algo, "seed": args.seed, "val_success_rate": sr, "train_success_rate": train_sr}
    print(json.dumps({**out, **disc}))


if __name__ == "__main__":
    main()
