"""K runs of one method acting as one policy: each step's action is the mean of the members'
deterministic actions (each its mirrored view's average where the run deploys it so).

Closed-loop SPTA fails a `val` scene from all its starts or from none, and which scenes fail
differs between training seeds (docs/experiments/2026-12-25-closed-loop-ensemble-probe.md); the
mean of several seeds' actions averages out what is each seed's own error. It costs K trainings
and K forward passes a step, so it is a method of its own (``closed-loop ×K``), never a setting
of ``closed-loop``.

An ensemble is made from finished runs (``illc ensemble --out ENS RUN...``) into a folder of its
own that holds every member's weights (``policy.pt``, ``{"config", "ensemble": [...]}``) and
``ensemble.json`` (the members' folders, seeds and SHA-256). ``train.load_policy`` loads it as
it loads a run, so ``illc eval --run ENS`` evaluates it like any other.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch
from torch import nn

from .nets import ActorCritic
from .presets import Config
from .run import read_file, save_atomic

ENSEMBLE_FILE = "ensemble.json"
"""What marks an ensemble's folder (its members' folders, seeds and SHA-256)."""
MEMBER_FIELDS = ("seed", "init_seed", "prior")
"""The config fields in which members may differ: a member is another seed of the same method."""


class EnsembleNet(nn.Module):
    """Members acting together; it has the evaluation's view of an :class:`ActorCritic`
    (``act`` deterministic, ``forward``'s value, the observation attributes), not a trainable one."""

    def __init__(self, members: list[ActorCritic]):
        super().__init__()
        if len(members) < 2:
            raise ValueError(f"an ensemble needs at least 2 members, got {len(members)}")
        first = members[0]
        if any((m.observation, m.obs_keys, m.use_depth) != (first.observation, first.obs_keys, first.use_depth)
               for m in members):  # fmt: skip
            raise ValueError("the members of an ensemble must read the same observation")
        self.members = nn.ModuleList(members)
        self.observation, self.obs_keys, self.use_depth = first.observation, first.obs_keys, first.use_depth
        self.use_rgb = first.use_rgb
        # The goal head's probe (`illc eval --head goal`) is one network's; an ensemble has none.
        self.goal = None

    @property
    def mirror_average(self) -> bool:
        """Whether each member averages its action with its mirrored view's (all alike)."""
        return all(m.mirror_average for m in self.members)

    @mirror_average.setter
    def mirror_average(self, on: bool) -> None:
        for m in self.members:
            m.mirror_average = on

    def forward(self, obs):
        """The members' mean ``(mu, log_std, value)`` (the value is what ``illc eval --record`` logs)."""
        outs = [m(obs) for m in self.members]
        return tuple(torch.stack(parts).mean(0) for parts in zip(*outs, strict=True))

    @torch.no_grad()
    def act(self, obs, deterministic: bool = True):
        """The mean of the members' deterministic actions: ``(action, u, log_prob, value)``, the
        last two the members' means. Sampling is refused: the mean of members is no density."""
        if not deterministic:
            raise ValueError("an ensemble acts deterministically only (the mean of its members' actions)")
        outs = [m.act(obs, deterministic=True) for m in self.members]
        a = torch.stack([o[0] for o in outs]).mean(0)
        u = ActorCritic.u_of_action(a)
        return a, u, torch.stack([o[2] for o in outs]).mean(0), torch.stack([o[3] for o in outs]).mean(0)


def sha256(path: Path) -> str:
    """The file's SHA-256 (hex)."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def name(algo: str, k: int) -> str:
    """The row name of ``k`` runs of ``algo`` acting together."""
    return f"{algo} ×{k}"


def _member(run: Path) -> tuple[dict, Config]:
    """A finished run's ``policy.pt`` and its config; a ValueError says what is missing."""
    file = run / "policy.pt"
    if not file.is_file():
        raise ValueError(f"{run} holds no trained policy (no policy.pt)")
    blob = read_file(file)
    if "ensemble" in blob:
        raise ValueError(f"{run} is an ensemble itself: give its members")
    return blob, Config.from_dict(blob["config"], str(file))


def _differences(a: Config, b: Config) -> list[str]:
    """The config fields (``section.field``) in which two runs differ, beyond ``MEMBER_FIELDS``."""
    da, db = a.to_dict(), b.to_dict()
    out = []
    for key in sorted(set(da) | set(db)):
        if key in MEMBER_FIELDS:
            continue
        va, vb = da.get(key), db.get(key)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += [f"{key}.{k}={va.get(k)!r} against {vb.get(k)!r}" for k in sorted(set(va) | set(vb))
                    if va.get(k) != vb.get(k)]  # fmt: skip
        elif va != vb:
            out.append(f"{key}={va!r} against {vb!r}")
    return out


def write_ensemble(runs: list[Path], out: Path) -> dict:
    """Writes the ensemble of ``runs`` (finished runs of one method, distinct seeds) into ``out``;
    returns ``ensemble.json``'s content. Refuses, before writing anything, members that differ in
    a field other than their seed, repeat a seed, or are not finished runs."""
    if len(runs) < 2:
        raise ValueError(f"an ensemble needs at least 2 runs, got {len(runs)}")
    blobs, cfgs = zip(*(_member(r) for r in runs), strict=True)
    for run, cfg in zip(runs[1:], cfgs[1:], strict=True):
        differ = _differences(cfgs[0], cfg)
        if differ:
            raise ValueError(f"{run} is not another seed of {runs[0]}: " + "; ".join(differ))
    seeds = [c.seed for c in cfgs]
    if len(set(seeds)) < len(seeds):
        raise ValueError(f"the runs repeat a seed ({seeds}): each member must be trained on its own")
    members = [
        {"run": str(r.resolve()), "seed": c.seed, "sha256": sha256(r / "policy.pt")}
        for r, c in zip(runs, cfgs, strict=True)
    ]
    manifest = {"algo": cfgs[0].algo, "name": name(cfgs[0].algo, len(runs)), "members": members}
    out.mkdir(parents=True, exist_ok=True)
    (out / ENSEMBLE_FILE).write_text(json.dumps(manifest, indent=2, ensure_ascii=False) + "\n")
    # policy.pt last: as in a run, the folder is finished when it exists.
    entries = [{"net": b["net"], **m} for b, m in zip(blobs, members, strict=True)]
    save_atomic({"config": blobs[0]["config"], "ensemble": entries}, out / "policy.pt")
    return manifest
