"""`python -m offboard_cli ...`: the same as `offboard ...`."""

import sys

from offboard_cli import main

sys.exit(main())
