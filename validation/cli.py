"""The ``sandswim`` command line: thin argument parsing over the library (filled in below)."""

import sys


def main(argv=None):
    print("sandswim: not yet implemented", file=sys.stderr)
    return 2
