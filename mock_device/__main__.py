"""``python -m mock_device ARGS``: the same as ``seres-hil mock ARGS``."""

import sys

from .cli import main

sys.exit(main(sys.argv[1:]))
