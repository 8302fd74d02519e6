"""The run summary reports hourglass energy over internal energy, and warns above 10 % (the rule LS-DYNA users
apply to glstat). Measured on the Forrestal case (docs/penetration.md): depths that follow the hourglass
control come with ratios of 0.4-0.75; the ratio is what tells such a run apart.
"""
import numpy as np
import pytest
from mpi4py import MPI

from fecrk.materials import LinearElastic
from fecrk.mesh import box_mesh
from fecrk.model import Model
from fecrk.solver import HOURGLASS_WARNING_RATIO, ExplicitSolver, SolverOptions, energy_warnings


def test_ratio_and_warning_from_the_energies():
    assert energy_warnings({"internal": 100.0, "hourglass": 10.0}) == (0.1, [])
    ratio, warnings = energy_warnings({"internal": 100.0, "hourglass": 60.0})
    assert ratio == 0.6 and len(warnings) == 1 and "60% of the internal energy" in warnings[0]
    assert energy_warnings({"internal": 0.0, "hourglass": 5.0}) == (None, [])
    assert energy_warnings({"kinetic": 1.0}) == (None, [])
    # the plain fe penetration on the paper mesh (docs/penetration.md): tangled cells gave these
    ratio, warnings = energy_warnings({"kinetic": 1.548e6, "internal": -3.216e5, "hourglass": 5.805e5,
                                       "bulk_viscosity": -4.843e5, "friction": 5.5e4})
    assert ratio is None and len(warnings) == 2
    assert warnings[0].startswith("internal energy is negative") and warnings[1].startswith("bulk_viscosity")
    assert energy_warnings({"internal": 100.0, "hourglass": 1.0, "bulk_viscosity": -1e-12}) == (0.01, [])
    assert HOURGLASS_WARNING_RATIO == 0.1
    # a peak during the run warns when the end value no longer does (the stiffness form gives it back)
    ratio, warnings = energy_warnings({"internal": 100.0, "hourglass": 5.0}, peak=(1.6, 1.3e-4))
    assert ratio == 0.05 and len(warnings) == 1 and "peaked at 160% of the internal energy at t = 0.00013 s" in warnings[0]
    assert energy_warnings({"internal": 100.0, "hourglass": 5.0}, peak=(0.08, 1e-4)) == (0.05, [])
    ratio, warnings = energy_warnings({"internal": 100.0, "hourglass": 60.0}, peak=(0.9, 1e-4))
    assert len(warnings) == 1 and "60% of the internal energy" in warnings[0]      # the end value is said once


def test_uniform_stretch_run_has_no_hourglass_and_no_warning():
    """A free cube stretched uniformly (affine velocity): internal energy, hourglass work zero to round-off."""
    md = box_mesh(MPI.COMM_SELF, [0, 0, 0], [1, 1, 1], [2, 2, 2])
    model = Model(md)
    model.add_part("block", LinearElastic(2400.0, 30e9, 0.2))
    model.initial_velocity = lambda X: np.column_stack([0.5 * (X[:, 0] - 0.5), 0 * X[:, 0], 0 * X[:, 0]])
    s = ExplicitSolver(model, SolverOptions(t_end=2e-3, progress_interval=None)).run().summary
    e = s["energies"]
    assert e["internal"] > 0.0 and abs(e["hourglass"]) <= 1e-12 * e["internal"]
    assert s["hourglass_ratio"] == pytest.approx(e["hourglass"] / e["internal"], abs=1e-15)
    assert s["warnings"] == []
