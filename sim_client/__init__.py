"""The simulator side of MSTT: worlds, data collection, demos, episode runner, evaluation.

Importing this package registers the Gymnasium ids (``mstt/Maze2D-Source-v0`` ...). It never imports torch.
"""
from sim_client.worlds import register_all as _register_all

_register_all()
