"""The K&C batch update (elastic screen in SIMD lanes) against the point-by-point kcc_update, bit for bit."""
import numpy as np
import pytest

from fecrk.materials import kcc_batch as kb
from fecrk.materials.base import KIND_ELASTIC, KIND_KCC
from fecrk.materials.kcc import P_RATE_ON, KCCConcrete, kcc_update
from fecrk.materials.pointdriver import run_path

FC = 39.9e6


@pytest.fixture(scope="module")
def material():
    return KCCConcrete.from_fc(FC)


@pytest.fixture(scope="module")
def states(material):
    """States of five driver paths (elastic, hardening, softening, cut-off, compacted), some scaled inside
    the surfaces, with random strain increments from 1e-7 to 1e-4."""
    rng = np.random.default_rng(7)
    rows_s, rows_h = [], []
    for path, extra in (("uuc", {}), ("tension", {}), ("txc", {"confinement": 20e6}), ("hydrostatic", {}),
                        ("biaxial", {})):
        r = run_path(material, path, steps=200, hydro_steps=50, return_states=True, **extra) if path == "txc" \
            else run_path(material, path, steps=200, return_states=True)
        rows_s.append(r["_stress"])
        rows_h.append(r["_history"])
    s_all, h_all = np.concatenate(rows_s), np.concatenate(rows_h)
    n = 3001                                      # not a multiple of the batch: a partial last batch
    pick = rng.integers(0, s_all.shape[0], n)
    stress = s_all[pick] * np.where(rng.random(n) < 0.5, rng.random(n), 1.0)[:, None]
    deps = rng.standard_normal((n, 6)) * (10.0 ** rng.uniform(-7, -4, n))[:, None]
    return stress, h_all[pick].copy(), deps


def _batch_run(params, stress, history, deps, dt, h, failed=()):
    """kcc_batch_update over batches of LANES points as the FE loop drives it; returns (stress, history,
    modulus, screened) with the modulus -7 and the stress unchanged where a lane is flagged failed."""
    n = stress.shape[0]
    out_s, out_h, out_m = stress.copy(), history.copy(), np.full(n, -7.0)
    screened = np.zeros(n, dtype=bool)
    kw = np.zeros(kb.KCC_ROWS * kb.LANES)
    sbuf, dbuf = np.zeros(6), np.zeros(6)
    rows6 = np.arange(6)
    for k0 in range(0, n, kb.LANES):
        nb = min(kb.LANES, n - k0)
        for c in range(nb):
            kw[(kb.KB_S + rows6) * kb.LANES + c] = out_s[k0 + c]
            kw[(kb.KB_E + rows6) * kb.LANES + c] = deps[k0 + c]
            kw[kb.KB_LEN * kb.LANES + c] = h
            kw[kb.KB_KFAIL * kb.LANES + c] = 1.0 if k0 + c in failed else 0.0
            kw[kb.KB_MOD * kb.LANES + c] = -7.0
        kb.kcc_batch_update(kw, nb, params, out_h, np.arange(n), k0, dt, sbuf, dbuf)
        for c in range(nb):
            out_s[k0 + c] = kw[(kb.KB_S + rows6) * kb.LANES + c]
            out_m[k0 + c] = kw[kb.KB_MOD * kb.LANES + c]
            screened[k0 + c] = kw[kb.KB_ELASTIC * kb.LANES + c] != 0.0
    return out_s, out_h, out_m, screened


def test_batch_update_is_kcc_update_bit_for_bit(material, states):
    stress, history, deps = states
    dt, h = 1e-6, 0.02
    ref_s, ref_h = stress.copy(), history.copy()
    ref_m = np.array([kcc_update(material.params, ref_s[i], ref_h[i], deps[i], dt, h) for i in range(len(deps))])
    failed = {5, 17, 3000}
    out_s, out_h, out_m, screened = _batch_run(material.params, stress, history, deps, dt, h, failed)
    ok = np.array([i not in failed for i in range(len(deps))])
    # both kinds of lanes are exercised: the screen passes about half of them
    assert 0.3 < screened[ok].mean() < 0.8
    assert np.array_equal(out_s[ok].view(np.int64), ref_s[ok].view(np.int64))
    assert np.array_equal(out_h[ok].view(np.int64), ref_h[ok].view(np.int64))
    assert np.array_equal(out_m[ok].view(np.int64), ref_m[ok].view(np.int64))
    # failed lanes are left alone
    bad = ~ok
    assert np.array_equal(out_s[bad], stress[bad]) and np.array_equal(out_h[bad], history[bad])
    assert np.all(out_m[bad] == -7.0)


def test_batch_ready_needs_one_kcc_part_without_rate_effects(material):
    params = np.zeros((3, material.params.size))
    params[0] = material.params
    params[1] = KCCConcrete.from_fc(FC, rate_effects=True).params
    assert params[1, P_RATE_ON] == 1.0
    kinds = np.array([KIND_KCC, KIND_KCC, KIND_ELASTIC])
    points = np.arange(8)
    assert kb.batch_ready(points, 0, 8, np.zeros(8, dtype=np.int64), kinds, params, KIND_KCC)
    assert not kb.batch_ready(points, 0, 8, np.ones(8, dtype=np.int64), kinds, params, KIND_KCC)
    assert not kb.batch_ready(points, 0, 8, np.full(8, 2, dtype=np.int64), kinds, params, KIND_KCC)
    mixed = np.zeros(8, dtype=np.int64)
    mixed[7] = 2
    assert not kb.batch_ready(points, 0, 8, mixed, kinds, params, KIND_KCC)
    assert kb.batch_ready(points, 0, 7, mixed, kinds, params, KIND_KCC)


def test_batch_update_follows_cracked_points_bit_for_bit(material, states):
    """Points with open or closed cracks (main's crack closure and re-opening, which kcc_update does before
    its screen) go to kcc_update: over steps whose volume change flips sign, the batch stays kcc_update's."""
    stress, history, deps = states
    rng = np.random.default_rng(3)
    dt, h = 1e-6, 0.02
    ref_s, ref_h = stress.copy(), history.copy()
    out_s, out_h = stress.copy(), history.copy()
    seen_open = seen_closed = 0
    for step in range(12):
        d = deps * rng.uniform(0.1, 1.0, (len(deps), 1))
        d[:, :3] += (1e-5 if step % 2 else -1e-5) * rng.random((len(deps), 1))
        seen_open += int(np.sum(ref_h[:, kb.H_CRACK] > 0.0))
        seen_closed += int(np.sum((ref_h[:, kb.H_CRACK] == 0.0) & (ref_h[:, kb.H_CRACK_MAX] > 0.0)))
        ref_m = np.array([kcc_update(material.params, ref_s[i], ref_h[i], d[i], dt, h) for i in range(len(d))])
        out_s, out_h, out_m, _ = _batch_run(material.params, out_s, out_h, d, dt, h)
        assert np.array_equal(out_s.view(np.int64), ref_s.view(np.int64))
        assert np.array_equal(out_h.view(np.int64), ref_h.view(np.int64))
        assert np.array_equal(out_m.view(np.int64), ref_m.view(np.int64))
    # both kinds of cracked lanes were exercised: open cracks and closed ones that may re-open
    assert seen_open > 100 and seen_closed > 100


def test_batch_update_of_undamaged_batches_bit_for_bit(material, states):
    """Batches whose lanes are all undamaged and in the EOS table's first segment take the lean screen
    (kcc_batch._screen_lanes_lean): elastic lanes and returning ones (hardening, KB_YR unused) as kcc_update."""
    stress, history, deps = states
    lam = history[:, kb.H_LAMBDA]
    fresh = np.nonzero((lam == 0.0) & (history[:, kb.H_CRACK_MAX] == 0.0)
                       & (history[:, kb.H_EPS_V_MIN] > material.params[kb.P_EOS_EPS + 1] * 0.5))[0]
    assert fresh.size >= 150
    s, h = stress[fresh].copy(), history[fresh].copy()
    d = deps[fresh] * 0.5                        # stays in the first EOS segment; some lanes yield
    dt, length = 1e-6, 0.02
    ref_s, ref_h = s.copy(), h.copy()
    ref_m = np.array([kcc_update(material.params, ref_s[i], ref_h[i], d[i], dt, length) for i in range(len(d))])
    out_s, out_h, out_m, screened = _batch_run(material.params, s, h, d, dt, length)
    # the batches qualify for the lean screen (the check of kcc_batch_update, in numpy), and both kinds of lanes
    eps = (h[:, kb.H_EPS_V] + (d[:, 0] + d[:, 1] + d[:, 2])) - h[:, kb.H_EPS_V_PL]
    first = np.minimum(eps, h[:, kb.H_EPS_V_MIN]) >= material.params[kb.P_EOS_EPS + 1]
    assert first.mean() > 0.95
    assert 0.05 < screened.mean() < 0.95
    assert np.array_equal(out_s.view(np.int64), ref_s.view(np.int64))
    assert np.array_equal(out_h.view(np.int64), ref_h.view(np.int64))
    assert np.array_equal(out_m.view(np.int64), ref_m.view(np.int64))
