"""`python -m safenav.cli`, the same as `safenav`."""

import sys

from safenav.cli.main import main

sys.exit(main())
