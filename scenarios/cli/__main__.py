"""``python3 -m scenarios.cli``: the `toast` command."""
import sys

from scenarios.cli import main

sys.exit(main())
