#!/usr/bin/env python3
"""The identify node as a program: `python nodes/identifier.py --help`.

Thin on purpose: arguments, config and the typed run() live in
:mod:`auv_excite.cli.middleware` and :mod:`auv_excite.middleware.nodes`.
"""

import sys

from auv_excite.cli.middleware import node_main

if __name__ == "__main__":
    sys.exit(node_main("identify"))
