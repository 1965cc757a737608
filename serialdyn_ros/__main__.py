"""Run the serialdyn command line interface as ``python -m serialdyn_ros``."""

import sys

from serialdyn_ros.cli import main

if __name__ == '__main__':
    sys.exit(main())
