"""The MSTT wire contract: world specs, codec and protocol.

Importable with numpy + msgpack only (no torch, no mujoco).
"""
from shared.specs import WorldSpec, get_spec, SPECS

__all__ = ["WorldSpec", "get_spec", "SPECS"]
