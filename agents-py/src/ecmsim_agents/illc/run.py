"""A training run's state as its phases pass it on (:class:`Run`), and the one writer of its files
(:class:`RunFiles`): every weight file, the checkpoint and the CSV logs.

A run folder holds:

* ``config.json``: the run's :class:`~.presets.Config`;
* ``checkpoint.pt``: the phase to resume and everything it needs (``RunFiles.checkpoint``);
* weight files, each ``{"config", "net", ...}`` and loadable by ``train.load_policy``:
  ``prior.pt`` (the BC prior, a ``bc`` run's config), ``prior_last.pt`` (its last epoch, beside a
  validated one), ``policy_round{R}.pt`` (closed-loop after round R), ``best.pt`` (the adversarial
  phase's best validated iterate so far), ``policy_last.pt`` (its last iterate) and ``policy.pt``
  (what the run keeps, written last: a run is finished when it exists);
* ``bc_log.csv``, ``rounds_log.csv``, ``log.csv`` (the adversarial phase, one row an iteration).
"""

from __future__ import annotations

import csv
import json
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch

from ..client import Client
from ..demos import DemoDataset
from .nets import ActorCritic
from .presets import Config
from .scalars import Scalars

# The phases a checkpoint may name, in the order a run goes through them.
PHASES = ("bc", "rounds", "adversarial", "done")


class RunFileError(ValueError):
    """A run folder's file that cannot be read (missing, damaged, or not this learner's), named
    with what to do; ``illc`` prints it as one line."""


def read_file(path: Path) -> dict:
    """A file :class:`RunFiles` wrote (weights or a checkpoint), or a :class:`RunFileError`."""
    try:
        blob = torch.load(path, weights_only=False)
    except FileNotFoundError as e:
        raise RunFileError(f"{path}: no such file") from e
    except Exception as e:  # torch raises RuntimeError, UnpicklingError, EOFError … on a damaged file
        why = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise RunFileError(f"{path}: damaged, or not a file this learner wrote ({why}); train the run again") from e
    if not isinstance(blob, dict):
        raise RunFileError(f"{path}: not a file this learner wrote (a {type(blob).__name__}, not its dict)")
    return blob


def save_atomic(obj, path: Path) -> None:
    """``torch.save`` to a temporary file, then rename: a crash never leaves half a file."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def write_rows(path: Path, rows: list[dict], *empty: str) -> None:
    """``rows`` as a CSV file (the header ``empty`` when there are none)."""
    # Every key of every row, in the order they first appear (a last row may add one).
    names = list(dict.fromkeys(k for row in rows for k in row)) if rows else list(empty)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=names)
        w.writeheader()
        w.writerows(rows)


class RunFiles:
    """The files of one run folder, each written atomically by one method."""

    PRIOR = "prior.pt"
    PRIOR_LAST = "prior_last.pt"
    BEST = "best.pt"
    LAST = "policy_last.pt"
    POLICY = "policy.pt"
    CHECKPOINT = "checkpoint.pt"

    def __init__(self, out: Path, cfg: Config):
        self.out = out
        self.cfg = cfg

    @staticmethod
    def round(r: int) -> str:
        """The weight file of closed-loop round ``r``."""
        return f"policy_round{r}.pt"

    def path(self, name: str) -> Path:
        """A file of this run."""
        return self.out / name

    def weights(self, name: str, net: dict, config: Config | None = None, **meta) -> Path:
        """Writes ``{"config", "net", **meta}`` as ``name``: this run's config unless ``config``
        (a prior is saved as the ``bc`` run it is)."""
        path = self.path(name)
        save_atomic({"config": (config or self.cfg).to_dict(), "net": net, **meta}, path)
        return path

    def load(self, name: str) -> dict | None:
        """A file written by :meth:`weights` or :meth:`checkpoint` (None if there is none)."""
        path = self.path(name)
        return read_file(path) if path.exists() else None

    def checkpoint(self, phase: str, net: dict, **state) -> None:
        """What resumes the run: the phase to run next, the net, that phase's own ``state`` and
        torch's random state (``torch_rng``), so that a run resumed at a phase's start draws what
        the uninterrupted run drew there (``restore_rng``)."""
        if phase not in PHASES:
            raise ValueError(f"phase {phase!r}: expected one of {', '.join(PHASES)}")
        saved = {"phase": phase, "net": net, **state, "torch_rng": torch.get_rng_state()}
        save_atomic(saved, self.path(self.CHECKPOINT))

    def config(self) -> None:
        """Writes ``config.json``."""
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "config.json").write_text(json.dumps(self.cfg.to_dict(), indent=2))

    def rows(self, name: str, rows: list[dict], *empty: str) -> None:
        """A CSV log of the run (``write_rows``)."""
        write_rows(self.path(name), rows, *empty)


@dataclass
class Run:
    """What a run's phases share. Each phase takes it, trains ``net``, checkpoints the next phase
    and returns it (``train.PHASE_STEPS``); the adversarial phase's own checkpoints stay at its
    last iteration, so that more iterations resume from there."""

    cfg: Config
    client: Client
    files: RunFiles
    net: ActorCritic
    demos: DemoDataset
    log: Callable[[str], None]
    scalars: Scalars
    validate: Callable[[ActorCritic], float] | None = None
    """SR (%) on the ``val`` split, where the run has one (None: nothing is validated)."""
    pool: str | None = None
    """An endpoint whose live servers share the adversarial phase's rollouts (``GroupPool``)."""
    grace: float = 0.0
    """Seconds to wait for a server that went away before failing."""
    phase: str = "bc"
    """The phase to run next."""
    resume: dict = field(default_factory=dict)
    """The checkpoint's state for the phase it names (empty when the phase starts afresh)."""

    def advance(self, phase: str, **state) -> Run:
        """Checkpoints the net at the start of ``phase`` (with its ``state``) and moves there."""
        self.files.checkpoint(phase, self.net.state_dict(), **state)
        self.phase, self.resume = phase, state
        return self


def restore_rng(state: dict) -> None:
    """Sets torch's random state to a checkpoint's ``torch_rng`` (a checkpoint written before it
    was kept has none: the run then resumes on other draws, as it always did)."""
    if state.get("torch_rng") is not None:
        torch.set_rng_state(state["torch_rng"])
