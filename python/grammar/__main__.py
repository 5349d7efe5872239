"""`python -m grammar ...`: the same command line as the `grammar` script, for environments (Blender's
Python, a cluster's job) where the script is not on PATH."""
import sys

from .cli import main

if __name__ == "__main__":  # importing grammar.__main__ (tests, tools) runs nothing
    sys.exit(main())
