"""ECMSim agents: protocol client, gymnasium and TorchRL environments, demonstrations, metrics.

Importing the package registers the gymnasium id ``ECMSim-v0``.
"""

from .client import Client, ECMSimError, Group, NoServerError, ServerError, StepResult, TransportError
from .gym_env import ECMSimEnv, ECMSimVectorEnv, register_envs

register_envs()

__all__ = [
    "Client",
    "ECMSimEnv",
    "ECMSimError",
    "ECMSimVectorEnv",
    "Group",
    "NoServerError",
    "ServerError",
    "StepResult",
    "TransportError",
]
