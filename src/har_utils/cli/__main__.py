"""`python -m har_utils.cli ...` = `har ...`."""

import sys

from . import main

sys.exit(main())
