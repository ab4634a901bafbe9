"""``python -m trajopt.cli``: the command line."""

import sys

from trajopt.cli.commands import main

sys.exit(main())
