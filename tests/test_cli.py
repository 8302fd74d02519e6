"""The command line as a user meets it: exit codes, one-line errors, outputs, MPI agreement."""
import json
import os

import numpy as np
import pytest

from conftest import assert_same_history, run_cli, serial_and_two_rank_histories
from fecrk.io import read_history


#: one subprocess each (~2.5 s): the unknown field and one range in the default run, the rest slow (the same
#: refusals run in-process in test_bad_inputs.py's table, and as real processes in test_bad_input_in_a_real_process)
@pytest.mark.parametrize("setting,field,allowed", [
    ("foo=1", "foo", "allowed"), ("density=-5", "density", "(0, inf)"),
    pytest.param("poissons_ratio=0.7", "poissons_ratio", "(-1, 0.5)", marks=pytest.mark.slow),
    pytest.param("t_end=-1", "t_end", "(0, inf)", marks=pytest.mark.slow),
])
def test_bad_input_exits_2_with_one_line_naming_the_field(tmp_path, setting, field, allowed):
    r = run_cli("run", "wave-bar", "--out", str(tmp_path), "--set", setting)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and allowed in lines[0]
    assert not os.path.exists(tmp_path / "history.csv")       # refused before any step


def test_list_and_toml_scene(tmp_path):
    r = run_cli("list")
    assert r.returncode == 0 and "wave-bar" in r.stdout and "hourglass-cube" in r.stdout
    toml = tmp_path / "bar.toml"
    toml.write_text('scene = "wave-bar"\ncells = 20\nprogress_interval = 0\n')
    r = run_cli("run", str(toml), "--out", str(tmp_path / "o"))
    assert r.returncode == 0, r.stderr
    s = json.load(open(tmp_path / "o" / "summary.json"))
    for key in ("scene", "method", "cells", "nodes", "steps", "wall_s", "ns_per_element_cycle", "energy_error",
                "t_end"):
        assert key in s
    assert s["cells"] == 20 and s["scene"] == "wave-bar"
    assert os.path.exists(tmp_path / "o" / "fields.xdmf")
    header = open(tmp_path / "o" / "history.csv").readline()
    assert "kinetic [J]" in header and "time [s]" in header


@pytest.mark.mpi
def test_two_ranks_give_the_serial_history(tmp_path):
    """mpirun -n 2 fecrk run wave-bar: the same history as one rank, to round-off."""
    args = ["run", "wave-bar", "--set", "cells=60", "--set", "progress_interval=0"]
    h1, h2 = serial_and_two_rank_histories(tmp_path, args)
    assert_same_history(h1, h2, ("time", "kinetic", "internal", "external_work"), rtol=1e-10, atol_scale=1e-14)
    s2 = json.load(open(tmp_path / "two" / "summary.json"))
    s1 = json.load(open(tmp_path / "one" / "summary.json"))
    assert s2["ranks"] == 2 and s2["cells"] == s1["cells"] and s2["nodes"] == s1["nodes"]
    assert np.isclose(s2["l2_velocity_error"], s1["l2_velocity_error"], rtol=1e-10)


@pytest.mark.mpi
def test_two_ranks_agree_on_uuc_with_conversion(tmp_path):
    """mpirun -n 2 on the coupled uuc scene: conversion happens, and the history matches one rank to
    round-off up to the peak load with plain sums. Past the peak the cube's homogeneous softening state is
    unstable and cracks open and close in the residual stage (crack reclosure), so plain-sum round-off grows
    to a few 1e-3 of the peak load (measured 2.6e-3); with ``reproducible_sums`` the two runs are the same
    bits over the whole history, conversions included."""
    histories = {}
    for exact in ("false", "true"):
        args = ["run", "uuc", "--set", "progress_interval=0", "--set", f"reproducible_sums={exact}"]
        r1 = run_cli(*args, "--out", str(tmp_path / f"one-{exact}"))
        r2 = run_cli(*args, "--out", str(tmp_path / f"two-{exact}"), ranks=2)
        assert r1.returncode == 0 and r2.returncode == 0, r2.stderr
        s1 = json.load(open(tmp_path / f"one-{exact}" / "summary.json"))
        assert s1["method"] == "coupled" and s1["rk_points"] > 0
        histories[exact] = (read_history(tmp_path / f"one-{exact}" / "history.csv"),
                            read_history(tmp_path / f"two-{exact}" / "history.csv"))
    h1, h2 = histories["false"]
    assert len(h1["time"]) == len(h2["time"])
    upto = np.arange(len(h1["time"])) <= int(np.argmax(h1["axial_load"]))
    assert upto.sum() > 20
    for key in ("axial_load", "internal", "kinetic", "rk_points"):
        scale = np.abs(h1[key]).max()
        np.testing.assert_allclose(h2[key][upto], h1[key][upto], rtol=1e-9, atol=1e-12 * scale)
    h1, h2 = histories["true"]
    assert h1["rk_points"][-1] > 0
    for key in ("axial_load", "deflection", "rk_points", "points_converted"):
        np.testing.assert_array_equal(h2[key], h1[key])
    for key in ("internal", "kinetic"):          # energies are allreduced: their last bits follow the ranks
        np.testing.assert_allclose(h2[key], h1[key], rtol=0.0, atol=1e-12 * np.abs(h1[key]).max())
