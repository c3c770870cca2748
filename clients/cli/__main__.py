"""``python -m handgraph.clients.cli``: the `handgraph` command."""

import sys

from .main import main

sys.exit(main())
