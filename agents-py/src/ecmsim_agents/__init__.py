"""ECMSim agents: protocol client, gymnasium and TorchRL environments, demonstrations, metrics.

Importing the package registers the gymnasium id ``ECMSim-v0``. ``ECMSimTorchEnv`` (TorchRL) is
imported on first use, so that the rest does not pay for importing torch.
"""

from .client import (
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
from .gym_env import ECMSimEnv, ECMSimVectorEnv, register_envs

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
