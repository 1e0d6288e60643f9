"""``python -m torchagent.cli ...``: the ``torchagent`` command."""
import sys

from . import main

sys.exit(main())
