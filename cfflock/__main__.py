"""`python -m cfflock` runs the CLI."""

import sys

from cfflock.cli import main

sys.exit(main())
