"""`python -m certify ...` entry point."""

import sys

from certify.cli import main

sys.exit(main())
