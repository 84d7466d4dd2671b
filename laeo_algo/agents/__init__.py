"""The agents, one file per method: ``laeo``, ``gcrl``, ``bc``, ``td3bc`` (with the oracle),
``oril`` and ``purl``; :mod:`laeo_algo.agents.base` holds what they share (configs, the agent
interface) and :mod:`laeo_algo.sampling` the device data and the batch samplers they draw
from. Each file owns its config dataclass, presets, losses, jitted update and ``act``. The
registry of method names is :mod:`laeo_algo.registry`.
"""
