"""The energy ledger (fecrk.energy): named terms, the balance, the scale, checkpoint round trip."""
import numpy as np
import pytest
from mpi4py import MPI

from fecrk.energy import BASE_TERMS, EnergyLedger

COMM = MPI.COMM_SELF


def test_base_terms_and_history_columns():
    ledger = EnergyLedger()
    assert ledger.names == [name for name, _ in BASE_TERMS]
    assert ledger.columns()[-1] == ("energy_error", "-")
    assert all(unit == "J" for _, unit in ledger.columns()[:-1])


def test_register_is_idempotent_and_checks_the_side():
    ledger = EnergyLedger()
    k = ledger.register("contact", "stored")
    assert ledger.register("contact", "stored") == k == len(BASE_TERMS)
    with pytest.raises(ValueError, match="registered as stored"):
        ledger.register("contact", "dissipated")
    with pytest.raises(ValueError, match="allowed: kinetic, stored, dissipated, work"):
        ledger.register("spent", "lost")


def test_balance_formula_with_every_side():
    """error = |KE + stored + dissipated - work - KE_0| / max(KE, held, |work|), the max over the run."""
    ledger = EnergyLedger()
    friction = ledger.register("friction", "dissipated")
    ledger.initial_kinetic = 2.0
    ledger.begin_step()
    ledger.step[ledger.index("internal")] = 3.0
    ledger.step[ledger.index("hourglass")] = 0.25
    ledger.step[friction] = 0.75
    ledger.step[ledger.index("external_work")] = 5.0
    ledger.commit()
    e = ledger.global_values(kinetic_local=3.5, comm=COMM)     # 3.5 + 4 - 5 - 2 = 0.5 off
    assert e["friction"] == 0.75 and e["internal"] == 3.0 and e["kinetic"] == 3.5
    assert e["energy_error"] == pytest.approx(0.5 / 5.0, rel=1e-15)
    # the scale is the largest seen so far: a later, smaller state is measured against it
    ledger.totals[ledger.index("external_work")] = 0.0
    ledger.totals[ledger.index("internal")] = 0.0
    ledger.totals[ledger.index("hourglass")] = 0.0
    ledger.totals[friction] = 0.0
    e = ledger.global_values(kinetic_local=2.0, comm=COMM)
    assert e["energy_error"] == 0.0 and ledger.scale == 5.0


def test_step_increments_are_summed_before_they_reach_the_totals():
    """Two contributors' increments of one step reach a total as one sum, in one order."""
    ledger = EnergyLedger()
    k = ledger.index("internal")
    ledger.totals[k] = 1.0
    ledger.begin_step()
    ledger.step[k] += 1e-16
    ledger.step[k] += 1e-16
    ledger.commit()
    assert ledger.totals[k] == 1.0 + 2e-16          # not (1 + 1e-16) + 1e-16 == 1.0
    ledger.begin_step()
    ledger.commit()
    assert ledger.totals[k] == 1.0 + 2e-16


def test_state_round_trip():
    a = EnergyLedger()
    a.register("contact", "stored")
    a.totals[:] = list(np.arange(len(a.totals), dtype=float))
    a.initial_kinetic, a.scale = 0.5, 7.0
    b = EnergyLedger()
    b.register("contact", "stored")
    b.restore(a.state())
    assert b.totals[1:] == a.totals[1:] and b.initial_kinetic == 0.5 and b.scale == 7.0
