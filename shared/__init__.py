"""The MSTT wire contract: the world-spec type, codec and protocol.

Importable with numpy + msgpack only (no torch, no mujoco).
"""
from shared.specs import WorldSpec

__all__ = ["WorldSpec"]
__version__ = "0.1.0"
