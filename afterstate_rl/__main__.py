import sys

from afterstate_rl.cli import main

sys.exit(main())
