"""``python -m localillum``: the command line."""

import sys

from localillum.commands import main

sys.exit(main())
