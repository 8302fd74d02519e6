"""Write tests/data/reference_rows.json: the final history row and key results of small scene runs.

Run once on a tree whose results are trusted (before a refactor); tests/test_reference_rows.py
runs the same cases and compares. Usage: .venv/bin/python scripts/reference_rows.py [NAME ...]
(names given: only those rows are rewritten, the others are kept).
"""
import json
import os
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "tests"))
from reference_cases import CASES, run_case  # noqa: E402

if __name__ == "__main__":
    path = os.path.join(HERE, "..", "tests", "data", "reference_rows.json")
    names = sys.argv[1:] or list(CASES)
    unknown = [n for n in names if n not in CASES]
    if unknown:
        sys.exit(f"unknown case(s) {unknown}; the cases are {sorted(CASES)}")
    out = {}
    if sys.argv[1:]:
        with open(path) as f:
            out = json.load(f)
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            out[name] = run_case(name, os.path.join(tmp, name))
            print(name, out[name]["summary"], flush=True)
    with open(path, "w") as f:
        json.dump(out, f, indent=1, sort_keys=True)
    print("wrote", path)
