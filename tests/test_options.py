"""Solver options: one declaration each (fecrk.options); SolverOptions, its validate() and the scene fields
all follow from it."""
import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from fecrk import options
from fecrk.options import DECLARATIONS, OPTIONS, REQUIRED, OptionError, SolverOptions
from fecrk.scenes import COMMON_FIELDS, SCENES, SceneError

NUMERIC = [o for o in DECLARATIONS if o.kind in (int, float)]
GIVEN = dict(t_end=1.0)          # the one option without a default


def make(**values):
    return SolverOptions(**dict(GIVEN, **values))


def refused(match, **values):
    with pytest.raises(OptionError) as info:
        make(**values).validate()
    message = str(info.value)
    assert "\n" not in message
    assert match in message, message
    return message


def outside(o):
    """Values just outside each end of the declared range (an infinite end: inf itself, or beyond int64)."""
    if o.kind is int:
        low = o.low if o.open_low else o.low - 1
        high = o.high if o.open_high else o.high + 1
        return [int(v) if np.isfinite(v) else (options.INT64_MIN - 1 if v < 0 else options.INT64_MAX + 1)
                for v in (low, high)]
    low = o.low if o.open_low else np.nextafter(o.low, -np.inf)
    high = o.high if o.open_high else np.nextafter(o.high, np.inf)
    return [float(low), float(high)]


def inside(o):
    """Values just inside each end of the declared range."""
    if o.kind is int:
        return [int(o.low) + int(o.open_low), min(o.high, options.INT64_MAX) - int(o.open_high)]
    low = np.nextafter(o.low, np.inf) if o.open_low else o.low
    high = np.nextafter(o.high, -np.inf) if o.open_high or o.high == np.inf else o.high
    return [float(low), float(high)]


# ---- the declarations and the dataclass -----------------------------------------------------------
def test_dataclass_fields_are_the_declarations_with_todays_defaults():
    fields = dataclasses.fields(SolverOptions)
    assert [f.name for f in fields] == [o.name for o in DECLARATIONS]
    for f in fields:
        o = OPTIONS[f.name]
        assert (f.default is dataclasses.MISSING) == (o.default is REQUIRED), f.name
        if o.default is not REQUIRED:
            assert f.default == o.default and type(f.default) is type(o.default), f.name
    # the defaults of the hand-written dataclass this replaces
    assert make() == SolverOptions(
        t_end=1.0, method="fe", dt_safety=0.9, dt_fixed=None, dt_floor_ratio=1e-3, hourglass=0.1,
        bulk_quadratic=1.5, bulk_linear=0.06, check_corners=True, threads=1, energy_error_limit=0.2, output_dir=None,
        history_interval=None, field_interval=None, checkpoint_interval=None, progress_interval=5.0,
        max_steps=50_000_000, rk_support=1.01, rk_integration="gauss", trigger_variable="delta",
        trigger_threshold=1.995, blend_inner=1.0, blend_outer=2.0)
    with pytest.raises(TypeError):
        SolverOptions()                                       # t_end has no default
    assert SolverOptions(t_end=1e-3, method="rk").method == "rk"


def test_every_default_passes_validation():
    for o in DECLARATIONS:
        if o.default is not REQUIRED:
            assert o.problem(o.default) is None, o.name
    make().validate()
    assert options.problems({o.name: o.default for o in DECLARATIONS if o.default is not REQUIRED}) == []


def test_old_names_stay_importable():
    import fecrk
    from fecrk import solver
    assert solver.SolverOptions is SolverOptions and solver.OptionError is OptionError
    assert solver.METHODS == options.METHODS
    assert fecrk.SolverOptions is SolverOptions and fecrk.OptionError is OptionError


@pytest.mark.parametrize("o", NUMERIC, ids=lambda o: o.name)
def test_just_outside_each_end_is_refused_naming_field_and_range(o):
    for value in outside(o):
        message = refused(f"{o.name} = ", **{o.name: value})
        assert f"is outside the allowed range {o.allowed()}" in message, message
    # the cross-field checks out of the way: any blend inside [0, 100], any threshold with a stress trigger
    context = {k: v for k, v in dict(trigger_variable="pressure", blend_inner=0.0, blend_outer=100.0).items()
               if k != o.name}
    for value in inside(o):
        make(**context, **{o.name: value}).validate()


def test_ranges_kept_from_the_old_validate():
    text = {o.name: o.allowed() for o in DECLARATIONS}
    assert text["t_end"] == "(0, inf) s" and text["dt_safety"] == "(0, 1.5]" and text["dt_floor_ratio"] == "[0, 1)"
    assert text["hourglass"] == "[0, 0.5]" and text["bulk_quadratic"] == "[0, 10]" and text["bulk_linear"] == "[0, 1]"
    assert text["threads"] == "[1, 256]" and text["energy_error_limit"] == "(0, inf)" and text["rk_support"] == "[1, 3]"
    assert text["dt_fixed"] == "(0, inf) s or None" and text["max_steps"] == "[1, inf)"
    assert text["history_interval"] == text["field_interval"] == text["checkpoint_interval"] == "[0, inf) s or None"
    assert text["method"] == "{fe, rk, coupled}" and text["rk_integration"] == "{gauss, vci, selective}"
    assert text["blend_inner"] == text["blend_outer"] == "[0, 100]" and text["trigger_threshold"] == "(0, inf)"


def test_types_are_checked():
    for o in NUMERIC:
        refused("(a bool is not a number)", **{o.name: True})
        refused(o.name, **{o.name: "1"})
    for value in (1, 0, 1.0, np.float64(0.0)):
        refused("check_corners = ", check_corners=value)
    refused("(a number is not a bool)", check_corners=1)
    make(check_corners=np.bool_(False)).validate()
    refused("(not an int)", threads=2.5)
    refused("(not an int)", max_steps=3.0)
    refused("(beyond int64)", max_steps=2 ** 63)
    make(threads=np.int64(2), max_steps=2 ** 63 - 1).validate()
    make(hourglass=0, dt_fixed=1, rk_support=np.float32(2.0), t_end=np.int64(1)).validate()   # an int is a float
    refused("(not finite)", hourglass=float("nan"))
    refused("(beyond the float range)", t_end=10 ** 400)
    refused("method = 'FE'", method="FE")
    refused("(not a string)", trigger_variable=1)
    refused("hourglass = None", hourglass=None)
    refused("t_end = None", t_end=None)
    make(dt_fixed=None, progress_interval=None, output_dir=None).validate()
    import pathlib
    make(output_dir=pathlib.Path("out")).validate()


def test_trigger_threshold_has_a_range():
    refused("trigger_threshold = -1e+300 is outside the allowed range (0, inf)", trigger_threshold=-1e300)
    refused("trigger_threshold = 0", trigger_threshold=0.0)
    with pytest.raises(SceneError, match="trigger_threshold"):
        SCENES["uuc"].configure({"trigger_threshold": "-1e300"})


def test_delta_threshold_above_two_never_fires_and_is_refused():
    message = refused("trigger_threshold = 2.5 is outside the allowed range (0, 2]", trigger_variable="delta",
                      trigger_threshold=2.5)
    assert "delta" in message
    make(trigger_variable="delta", trigger_threshold=2.0).validate()
    make(trigger_variable="von_mises", trigger_threshold=2.5).validate()
    with pytest.raises(SceneError, match="trigger_threshold = 2.5"):
        SCENES["uuc"].configure({"trigger_threshold": 2.5})
    with pytest.raises(SceneError, match="trigger_threshold"):     # shear-block's 0.3 MPa is a stress
        SCENES["shear-block"].configure({"trigger_variable": "delta"})


def test_blend_outer_not_below_blend_inner():
    refused("blend_outer = 0.5 is outside the allowed range [blend_inner, 100]", blend_inner=1.0, blend_outer=0.5)
    make(blend_inner=1.5, blend_outer=1.5).validate()
    with pytest.raises(SceneError, match="blend_outer"):
        SCENES["wave-bar"].configure({"blend_inner": "3", "blend_outer": "2"})


def test_problems_lists_each_bad_value():
    found = options.problems({"hourglass": -1.0, "threads": 0, "blend_inner": 5.0, "blend_outer": 1.0, "x": 1})
    assert len(found) == 3 and found[0].startswith("hourglass") and found[1].startswith("threads")


# ---- the scenes' fields are the declarations ------------------------------------------------------
def field_range(f):
    return (f.kind, f.low, f.high, f.open_low, f.open_high, tuple(f.choices), f.unit)


def test_common_fields_are_the_scene_exposed_declarations():
    exposed = [o.name for o in DECLARATIONS if o.scene]
    assert list(COMMON_FIELDS) == exposed
    assert "dt_floor_ratio" in COMMON_FIELDS and "output_dir" not in COMMON_FIELDS
    assert COMMON_FIELDS["t_end"].default is None


@pytest.mark.parametrize("name", sorted(SCENES))
def test_scene_fields_and_solver_options_agree(name):
    cls = SCENES[name]
    fields = cls.all_fields()
    assert not set(cls.fields) & set(OPTIONS), "a scene field shadows a solver option"
    assert set(cls.overrides) <= set(COMMON_FIELDS)
    for o in DECLARATIONS:
        if not o.scene:
            assert o.name not in fields
            continue
        f = fields[o.name]
        default = cls.overrides.get(o.name, None if o.default is REQUIRED else o.default)
        assert f.default == default, o.name
        assert field_range(f) == field_range(o), o.name
        # the same values pass and fail through the scene and through SolverOptions
        if o.kind in (int, float):
            for value in outside(o):
                with pytest.raises(SceneError, match=f"{o.name} = .* is outside the allowed range"):
                    f.convert(o.name, value)
            for value in inside(o):
                assert f.convert(o.name, value) == value
                assert o.problem(value) is None
    scene = cls(cls.configure({}))
    opts = scene.solver_options(0.5, output_dir="somewhere")
    opts.validate()
    for o in DECLARATIONS:
        if o.scene and o.name != "t_end":
            assert getattr(opts, o.name) == scene.config[o.name], o.name
    assert opts.output_dir == "somewhere"
    assert opts.t_end == (scene.config["t_end"] or 0.5)


def test_scene_overrides_and_settings_reach_the_solver_options():
    scene = SCENES["shear-block"]
    config = scene.configure({"hourglass": "0.2", "threads": "2", "check_corners": "off", "t_end": "1e-3",
                              "dt_floor_ratio": "1e-4", "progress_interval": "0"})
    opts = scene(config).solver_options(5.0)
    assert opts.hourglass == 0.2 and opts.threads == 2 and opts.check_corners is False and opts.t_end == 1e-3
    assert opts.dt_floor_ratio == 1e-4 and opts.progress_interval == 0.0         # 0: silent
    assert opts.trigger_variable == "von_mises" and opts.trigger_threshold == 0.3e6 and opts.bulk_quadratic == 0.0


def test_scene_fields_refuse_bool_number_confusion():
    cls = SCENES["wave-bar"]
    for values, field in [({"hourglass": True}, "hourglass"), ({"threads": False}, "threads"),
                          ({"check_corners": 1}, "check_corners"), ({"threads": 2.5}, "threads"),
                          ({"max_steps": 1e300}, "max_steps"), ({"dt_floor_ratio": 1.0}, "dt_floor_ratio")]:
        with pytest.raises(SceneError, match=field):
            cls.configure(values)
    assert cls.configure({"threads": 2.0, "check_corners": "false"})["threads"] == 2


# ---- documentation and the module's weight ---------------------------------------------------------
def test_describe_lists_every_declaration():
    text, md = options.describe(), options.describe(markdown=True)
    for o in DECLARATIONS:
        assert o.name in text and f"`{o.name}`" in md
    assert "blend_outer >= blend_inner" in text and "API only" in text


def test_options_module_imports_neither_numba_nor_dolfinx():
    code = ("import sys, fecrk.options; bad = [m for m in sys.modules if m.split('.')[0] in "
            "('numba', 'dolfinx', 'mpi4py')]; print(bad); sys.exit(bool(bad))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
