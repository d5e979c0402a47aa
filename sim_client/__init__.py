"""The simulator side of MSTT: worlds, data collection, demos, episode runner, evaluation, and the
Zenoh clients.

Importing this package imports nothing heavy: the planner client and the protocol need only
``eclipse-zenoh``, ``msgpack`` and ``numpy`` (``pip install mstt[client]``). The worlds
(``sim_client.worlds``, ``mstt[sim]``) register their Gymnasium ids through Gymnasium's plug-in
entry point, or when :func:`sim_client.worlds.register_all` is called.
"""
