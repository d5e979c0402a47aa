"""The simulator side of MSTT: worlds, data collection, demos, episode runner, evaluation, and the
Zenoh clients.

Importing this package imports nothing heavy: the planner client and the protocol need only
``eclipse-zenoh``, ``msgpack`` and ``numpy`` (``pip install mstt``, the client role). Where
Gymnasium is installed (``mstt[sim]``), importing it also registers every world's Gymnasium ids
(``mstt/Maze2D-T1-v0``, ...; the env classes load only when made), so each of these works:

    import sim_client; gym.make("mstt/Maze2D-T1-v0")
    import sim_client.worlds; gym.make("mstt/VisualNav-Target-v0")
    gym.make("sim_client.worlds:mstt/FetchReachBox-Target-v0")       # no import needed

``import gymnasium`` alone does not (there is no Gymnasium plug-in entry point). Without
Gymnasium nothing is registered and the client role works as before.
"""
try:
    import gymnasium as _gymnasium  # noqa: F401
except ImportError:          # the client role: no worlds to register
    pass
else:
    from sim_client.worlds import register_all as _register_all

    _register_all()
