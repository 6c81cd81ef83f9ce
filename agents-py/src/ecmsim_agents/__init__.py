"""ECMSim agents: protocol client, gymnasium and TorchRL environments, demonstrations, metrics.

Importing the package registers the gymnasium id ``ECMSim-v0``. ``ECMSimTorchEnv`` (TorchRL) is
imported on first use, so that the rest does not pay for importing torch.

Importing it before torch also sets ``OMP_WAIT_POLICY=PASSIVE`` unless the environment sets it:
a learner here shares its cores with the server that renders its frames, and OpenMP's threads,
which spin between parallel regions by default, take those cores from it. Passive threads made
an evaluation 1.8 times faster on 2 cores with the same results to the bit (docs/benchmarks.md,
"OpenMP's wait policy").
"""

import os

# Read by OpenMP when torch loads it: only an import before torch's has an effect.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from .client import (  # noqa: E402
    Client,
    ECMSimError,
    Group,
    NoServerError,
    ProtocolError,
    ServerError,
    StepResult,
    TransportError,
    discover,
)
from .gym_env import ECMSimEnv, ECMSimVectorEnv, register_envs  # noqa: E402

register_envs()


def __getattr__(name: str):
    """Lazy attributes: ``ECMSimTorchEnv`` imports torch and TorchRL only when asked for."""
    if name == "ECMSimTorchEnv":
        from .torchrl_env import ECMSimTorchEnv

        return ECMSimTorchEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "Client",
    "ECMSimEnv",
    "ECMSimError",
    "ECMSimTorchEnv",
    "ECMSimVectorEnv",
    "Group",
    "NoServerError",
    "ProtocolError",
    "ServerError",
    "StepResult",
    "TransportError",
    "discover",
]
