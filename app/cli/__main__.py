"""``python -m app.cli``: the ``mavinspect`` command line (``main`` of app/cli/cli.py)."""

import sys

from app.cli.cli import main

if __name__ == "__main__":
    sys.exit(main())
