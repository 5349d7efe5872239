"""Runs pytest inside Blender: blender -b --factory-startup --python-exit-code 1 --python
tests/blender/run_pytest.py -- [pytest arguments]. Exits with pytest's status."""
import sys

import pytest

args = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else ["tests/blender"]
sys.exit(int(pytest.main(["-p", "no:cacheprovider", *args])))
