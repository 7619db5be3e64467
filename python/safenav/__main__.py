"""`python -m safenav`: the `safenav` command line."""

import sys

from safenav.cli import main

sys.exit(main())
