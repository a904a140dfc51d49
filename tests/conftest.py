"""The test suite's shared helper modules (``toy_batch``, ``e2e_utils``) live in this folder:
put it on ``sys.path`` for the tests in every subfolder, whatever pytest's import mode."""

import sys
from pathlib import Path

HERE = str(Path(__file__).resolve().parent)
if HERE not in sys.path:
    sys.path.insert(0, HERE)

# A developer's exported MLflow server must not receive the suite's runs, and the configs
# composed here must see the default SQLite store: clear it for the whole session (subprocesses
# inherit the cleaned environment).
import os  # noqa: E402

os.environ.pop("MLFLOW_TRACKING_URI", None)
