"""``python -m twsbr.cli`` is the same as ``twsbr``."""

import sys

from twsbr.cli.main import main

if __name__ == "__main__":
    sys.exit(main())
