#!/usr/bin/env python
"""Write tests/fixtures/model_golden/golden.json: the skeleton's outputs on a seeded recipe
(tests/models/model_golden_lib.py says which), checked by tests/models/test_model_golden.py.

Run it only when a change of the model's numbers is intended, and say so in the commit:
  PYTHONPATH=. OMP_NUM_THREADS=1 python scripts/make_model_golden.py
"""

import json
import sys
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1] / "tests"
sys.path[:0] = [str(TESTS), str(TESTS / "models")]

from model_golden_lib import PATH_PARTS, compute  # noqa: E402

if __name__ == "__main__":
    path = TESTS.joinpath(*PATH_PARTS)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(compute(), indent=1) + "\n")
    print(f"wrote {path} ({path.stat().st_size} bytes)")
