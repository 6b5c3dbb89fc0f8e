"""``python -m auv_excite``: the ``auv-excite`` command line."""

import sys

from auv_excite.cli.main import main

if __name__ == "__main__":
    sys.exit(main())
