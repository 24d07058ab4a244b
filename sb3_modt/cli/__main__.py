"""``python -m sb3_modt.cli``: the ``sb3-modt`` command."""

import sys

from sb3_modt.cli import main

sys.exit(main())
