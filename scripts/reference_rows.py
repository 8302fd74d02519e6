"""Write tests/data/reference_rows.json: the final history row and key results of small scene runs.

Run once on a tree whose results are trusted (before a refactor); tests/test_reference_rows.py
runs the same cases and compares. Usage: .venv/bin/python scripts/reference_rows.py
"""
import json
import os
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "tests"))
from reference_cases import CASES, run_case  # noqa: E402

if __name__ == "__main__":
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in CASES:
            out[name] = run_case(name, os.path.join(tmp, name))
            print(name, out[name]["summary"], flush=True)
    path = os.path.join(HERE, "..", "tests", "data", "reference_rows.json")
    with open(path, "w") as f:
        json.dump(out, f, indent=1, sort_keys=True)
    print("wrote", path)
