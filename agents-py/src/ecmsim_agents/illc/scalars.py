"""A run's scalars for TensorBoard, through TorchRL's loggers, beside the CSV logs.

``illc train --logger csv`` (the default) writes the CSV files alone (``bc_log.csv``,
``rounds_log.csv``, ``log.csv``). ``--logger tensorboard`` also writes their numeric columns as
TensorBoard scalars into ``RUN/tensorboard`` (``tensorboard --logdir RUN``): ``bc/…`` by epoch,
``rounds/…`` by round and ``adversarial/…`` by iteration, with each iteration's wall time.
"""

from __future__ import annotations

from pathlib import Path

LOGGERS = ("csv", "tensorboard")

# Counters that are the step itself, not something to plot against it.
_STEPS = {"epoch", "iteration", "round"}


class Scalars:
    """Where a run's rows go besides CSV: nowhere (``csv``), or TensorBoard event files."""

    def __init__(self, kind: str, out: Path):
        if kind not in LOGGERS:
            raise ValueError(f"logger {kind!r}: expected one of {', '.join(LOGGERS)}")
        self.kind = kind
        self._tb = None
        if kind == "tensorboard":
            from torchrl.record.loggers import TensorboardLogger

            self._tb = TensorboardLogger(exp_name="tensorboard", log_dir=str(out))

    def row(self, prefix: str, row: dict, step: int) -> None:
        """Logs every numeric field of ``row`` as ``prefix/field`` at ``step``."""
        if self._tb is None:
            return
        for k, v in row.items():
            if k in _STEPS or isinstance(v, bool) or not isinstance(v, (int, float)):
                continue
            self._tb.log_scalar(f"{prefix}/{k}", float(v), step)
        self._tb.experiment.flush()

    def close(self) -> None:
        """Flushes and closes the event files (idempotent)."""
        if self._tb is not None:
            self._tb.experiment.close()
            self._tb = None
