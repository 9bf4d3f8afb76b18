"""The command line: ``mavinspect``'s arguments and the command entry points (``sim``, ``fly``, ``eval``,
``autopilot start``), the fly config and its checks, and the values an option may take. ``python -m app.cli``
runs it (``__main__.py``; the console script is ``app.cli.cli:main``)."""
