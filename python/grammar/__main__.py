"""`python -m grammar ...`: the same command line as the `grammar` script, for environments (Blender's
Python, a cluster's job) where the script is not on PATH."""
import sys

from .cli import main

sys.exit(main())
