"""`python -m host`: the same command line as `host` (host.cli), e.g. for `python -X importtime -m host --help`."""

import sys

from host.cli import main

sys.exit(main())
