"""``python -m sb3_modt.data.collect``: the same as ``sb3-modt collect``."""

import sys

from sb3_modt.cli import main

sys.exit(main(["collect", *sys.argv[1:]]))
