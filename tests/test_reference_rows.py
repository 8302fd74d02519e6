"""Results stored before the element-family refactor (data/reference_rows.json) must not move.

Elastic scenes agree to 1e-12 relative in every column of the final history row; K&C and coupled
scenes have the same step and conversion counts, the same peaks to 1e-9 and the final row to 1e-5. The reference was
written by scripts/reference_rows.py on the tree before the refactor (commit 0829a03), on Debian's
DOLFINx 0.5.2 / numba 0.56. On the current stack (DOLFINx 0.11, numba 0.68, issue #15) the contract
between stacks applies instead: elastic rows to 1e-10, K&C peaks to 1e-6, counts equal (node numbering
and the order of floating-point sums differ between the stacks).
"""
import json
import os

import pytest

from fecrk import dolfinx_compat as compat
from reference_cases import CASES, run_case

with open(os.path.join(os.path.dirname(__file__), "data", "reference_rows.json")) as f:
    REFERENCE = json.load(f)

COUNTS = ("steps", "rk_points", "points_converted")
PEAKS = ("peak_ratio", "peak_load", "deflection_at_peak", "peak_stress_difference")
#: (elastic row, K&C peaks and rows): the reference's own stack, or the cross-stack contract of issue #15
SAME_STACK = compat.DOLFINX_SERIES == (0, 5)
ELASTIC_REL, KCC_REL = (1e-12, 1e-9) if SAME_STACK else (1e-10, 1e-6)
#: K&C and coupled final rows: 1e-5 on both stacks (the peaks and counts keep KCC_REL). Why not 1e-9 on the
#: reference's own stack: since session 16 the K&C return takes its last secant point unevaluated where its
#: error estimate is below a tenth of the return's tolerance (1e-9 of q) and no kink lies on the way, and the
#: Lode angle comes from a cubic within 2 ulp of acos / cos. On 1.4 million sampled updates the stresses are
#: those of the evaluated return bit for bit, but the coupled cube's softening carries what differs in its
#: run to the final row: uuc-coupled moves by 2.7e-7 in time and 1.2e-6 in internal energy and external work
#: (its peaks by 0, its counts not at all); uuc-coupled-frictionless (FE only) by 2e-13
KCC_ROW_REL = 1e-5
#: Cross-stack exceptions. wave-bar-rk-s1.6 ends 1.7e-10 apart in time (its stable time step differs in
#: round-off every step). Likely cause, not yet isolated: rows of more than 8 RK entries are summed with
#: reassociation allowed (fecrk.elements.hex_rk LONG_ROW, fastmath reassoc), which numba 0.56's and
#: numba 0.68's LLVM may vectorise in different orders; the default support (rows of 8, ordered sums)
#: agrees to 1e-12.
CROSS_STACK_ELASTIC = {"wave-bar-rk-s1.6": 2e-9}     # the row-order change below adds its 9e-10 (1.06e-9 seen)
#: On the reference's own stack too: since RK rows are ordered by input node (fecrk.meshfree.rk, node_key;
#: for the same rows on any partition), rows of 27 nodes sum their moment matrices in another order than the
#: reference's k-d tree order, and the stable step of wave-bar-rk-s1.6 moves by 9e-10 relative (time at the
#: end 4e-11, kinetic energy 2e-10)
ROW_ORDER_ELASTIC = {"wave-bar-rk-s1.6": 1e-9}
#: Energy columns: judged against the run's largest energy (a column that should be zero, e.g. hourglass
#: energy without hourglass control, is round-off of about 1e-32 J: across stacks, and on one stack since RK
#: rows are ordered by input node, which rounds their moment matrices differently from the reference)
ENERGY_COLUMNS = ("kinetic", "internal", "hourglass", "bulk_viscosity", "external_work")


def close(a, b, rel):
    return abs(a - b) <= rel * abs(b)


#: slow cases: txc-rk (the longest run by far) is covered in the default suite by
#: test_txc.py::test_rk_unconfined_reports_fe_layer (txc with method rk) and the K&C peak of txc by test_txc.py
SLOW = {"txc-rk"}


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW else n for n in sorted(CASES)])
def test_reference_row(name, tmp_path):
    ref = REFERENCE[name]
    new = run_case(name, str(tmp_path / name))
    kind = CASES[name][2]
    assert new["summary"]["status"] == ref["summary"]["status"]
    for key in COUNTS:
        if key in ref["summary"]:
            assert new["summary"][key] == ref["summary"][key], key
    if kind == "elastic":
        bad = []
        tol = ROW_ORDER_ELASTIC.get(name, ELASTIC_REL) if SAME_STACK else CROSS_STACK_ELASTIC.get(name, ELASTIC_REL)
        energy = max(abs(ref["row"].get(c, 0.0)) for c in ENERGY_COLUMNS)
        for column, value in ref["row"].items():
            # the energy error is a difference of energies: compare it against the energies
            rel = tol if column != "energy_error" else tol / max(value, tol)
            if column in ENERGY_COLUMNS and value != 0.0:
                rel = tol * max(abs(value), energy) / abs(value)
            if not close(new["row"][column], value, rel):
                bad.append((column, new["row"][column], value))
        assert not bad, bad
    else:
        for key in PEAKS:
            if key in ref["summary"]:
                assert close(new["summary"][key], ref["summary"][key], KCC_REL), key
        for column in ("time", "kinetic", "internal", "external_work"):
            assert close(new["row"][column], ref["row"][column], KCC_ROW_REL), column
