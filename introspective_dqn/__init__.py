"""introspective-dqn: introspective reinforcement learning on PyTorch / TorchRL.

Importing the package registers the Gymnasium ids it provides (the Mario
feature environment is imported lazily, only when it is made).
"""

from gymnasium.envs.registration import register, registry

__version__ = "0.1.0"

if "introspective_dqn/MarioFeatures-v0" not in registry:
    register(
        id="introspective_dqn/MarioFeatures-v0",
        entry_point="introspective_dqn.envs.mario:MarioFeaturesEnv",
    )
