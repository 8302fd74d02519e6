"""Results stored before the element-family refactor (data/reference_rows.json) must not move.

Elastic scenes agree to 1e-12 relative in every column of the final history row; K&C and coupled
scenes have the same step and conversion counts and the same peaks to 1e-9. The reference was
written by scripts/reference_rows.py on the tree before the refactor (commit 0829a03).
"""
import json
import os

import pytest

from reference_cases import CASES, run_case

with open(os.path.join(os.path.dirname(__file__), "data", "reference_rows.json")) as f:
    REFERENCE = json.load(f)

COUNTS = ("steps", "rk_points", "points_converted")
PEAKS = ("peak_ratio", "peak_load", "deflection_at_peak", "peak_stress_difference")


def close(a, b, rel):
    return abs(a - b) <= rel * abs(b)


@pytest.mark.parametrize("name", sorted(CASES))
def test_reference_row(name, tmp_path):
    ref = REFERENCE[name]
    new = run_case(name, str(tmp_path / name))
    kind = CASES[name][2]
    assert new["summary"]["status"] == ref["summary"]["status"]
    for key in COUNTS:
        if key in ref["summary"]:
            assert new["summary"][key] == ref["summary"][key], key
    if kind == "elastic":
        for column, value in ref["row"].items():
            # the energy error is a difference of energies: compare it against the energies
            rel = 1e-12 if column != "energy_error" else 1e-12 / max(value, 1e-12)
            assert close(new["row"][column], value, rel), (column, new["row"][column], value)
    else:
        for key in PEAKS:
            if key in ref["summary"]:
                assert close(new["summary"][key], ref["summary"][key], 1e-9), key
        for column in ("time", "kinetic", "internal", "external_work"):
            assert close(new["row"][column], ref["row"][column], 1e-9), column
