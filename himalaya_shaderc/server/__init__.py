"""The build server, opt-in: ``himalaya-shaderc-server start``, then
``himalaya-shaderc-server build ...`` runs builds in a warm process.

It sits above the CLI (it runs ``himalaya_shaderc.cli`` in its forked
builds); neither the CLI nor the library imports it.

- client.py: the console script's entry, which sends ``build`` to the server;
- commands.py: ``start``, ``stop``, ``status`` (click);
- protocol.py: the socket's place, the code's identity, the messages;
- daemon.py: the server process (its loop, and ``python -m`` entry);
- child.py: the forked child that runs one build;
- warm.py: the warm-up, in the server and in each child.
"""
