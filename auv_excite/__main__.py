import sys

from auv_excite.cli.main import main

sys.exit(main())
