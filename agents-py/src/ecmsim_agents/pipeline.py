"""Two half-batches of envs in turn, so that the server renders one while the policy runs on the
other: the ping-pong of EnvPool's async mode, over the split-phase ``step_async`` /
``step_wait`` that :class:`~ecmsim_agents.client.Group`, :class:`~ecmsim_agents.pool.GroupPool`
and :class:`~ecmsim_agents.gym_env.ECMSimVectorEnv` share.

In lock step a client computes actions, then waits for the server, which then waits for the
client. With two halves A and B the wait for A's step is spent on B's actions, and the other way
round, so that client and server on different cores both stay busy.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import Protocol

import numpy as np

from .client import ECMSimError, StepResult


class SplitStep(Protocol):
    """What :class:`PingPong` needs of a half: ``reset`` and the split-phase step."""

    def reset(self) -> StepResult:
        """Starts new episodes in every env."""

    def step_async(self, actions: np.ndarray) -> None:
        """Sends a step."""

    def step_wait(self) -> StepResult:
        """Waits for the step sent."""


class PingPong:
    """Steps ``halves[0]`` and ``halves[1]`` in turn with ``policy(result) -> actions``.

    Each item of :meth:`run` is ``(half, result, actions)``: the step ``half`` just finished,
    and the actions chosen on the observations before it.
    """

    def __init__(self, halves: tuple[SplitStep, SplitStep], policy: Callable[[StepResult], np.ndarray]):
        self.halves, self.policy = halves, policy

    def run(self, steps: int) -> Iterator[tuple[int, StepResult, np.ndarray]]:
        """``steps`` steps of each half (2 × ``steps`` items), starting from a reset of both."""
        a, b = self.halves
        last = [a.reset(), b.reset()]
        acts = [self.policy(last[0]), None]
        a.step_async(acts[0])
        try:
            for t in range(steps):
                # B's actions while A's step renders; then A's next actions while B's renders.
                acts[1] = self.policy(last[1])
                b.step_async(acts[1])
                last[0] = a.step_wait()
                yield 0, last[0], acts[0]
                if t + 1 < steps:
                    acts[0] = self.policy(last[0])
                    a.step_async(acts[0])
                last[1] = b.step_wait()
                yield 1, last[1], acts[1]
        finally:
            # Left early: a step still in flight is read, so that the halves stay usable.
            for half in (a, b):
                with contextlib.suppress(ECMSimError):
                    half.step_wait()
