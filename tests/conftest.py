"""The test suite's shared helper modules (``toy_batch``, ``e2e_utils``) live in this folder:
put it on ``sys.path`` for the tests in every subfolder, whatever pytest's import mode."""

import sys
from pathlib import Path

HERE = str(Path(__file__).resolve().parent)
if HERE not in sys.path:
    sys.path.insert(0, HERE)
