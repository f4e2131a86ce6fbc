"""``python -m cableplan ...``: the same command line as ``cableplan ...``."""
import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
