"""Every solver option, declared once: name, default, kind, range or choices, unit, help.

:class:`SolverOptions` (a dataclass), its :meth:`~SolverOptions.validate`, the common fields of every
scene (:data:`fecrk.scenes.COMMON_FIELDS`) and ``fecrk list -v`` are all generated from
:data:`DECLARATIONS`; nothing else types a range. This module imports nothing from fecrk, DOLFINx or
numba (numpy only), so it is cheap to import.

Types are checked strictly: a bool is never a number and a number never a bool; an int is a fine
float; an int option refuses 2.5, 3.0 and values beyond int64. Every refusal is one line of the form
``NAME = VALUE is outside the allowed range RANGE``, sometimes followed by the reason in parentheses.
"""
from __future__ import annotations

import dataclasses
import math
import os
from typing import Any, Optional

import numpy as np

INT64_MIN, INT64_MAX = -2 ** 63, 2 ** 63 - 1

METHODS = ("fe", "rk", "coupled")
RK_INTEGRATIONS = ("gauss", "vci", "selective")
HOURGLASS_FORMS = ("viscous", "stiffness")
INTEGRATIONS = ("reduced", "selective")


class OptionError(ValueError):
    """A solver option is outside its allowed range."""


class _Required:
    """Sentinel default of an option that has none (it must be given)."""

    def __repr__(self):
        return "REQUIRED"


REQUIRED = _Required()


# ---- range text and value checks, shared with the scene fields (fecrk.scenes.base.Field) ----------
def allowed_text(kind: type, low: float = -np.inf, high: float = np.inf, open_low: bool = False,
                 open_high: bool = False, choices: tuple = (), unit: str = "", nullable: bool = False) -> str:
    """The allowed range as shown in messages and listings, e.g. ``(0, 1.5]``, ``[0, inf) s or None``."""
    if choices:
        text = "{" + ", ".join(map(str, choices)) + "}"
    elif kind is bool:
        text = "{true, false}"
    elif kind is str:
        text = "any string"
    else:
        lo = "(" if open_low or low == -np.inf else "["
        hi = ")" if open_high or high == np.inf else "]"
        text = f"{lo}{low:g}, {high:g}{hi}" + (f" {unit}" if unit else "")
    return text + (" or None" if nullable else "")


def _is_bool(value) -> bool:
    return isinstance(value, (bool, np.bool_))


def value_problem(kind: type, value, low: float = -np.inf, high: float = np.inf, open_low: bool = False,
                  open_high: bool = False, choices: tuple = (), nullable: bool = False,
                  path: bool = False) -> Optional[str]:
    """None if ``value`` is allowed, else the reason: "" (plainly out of range) or " (why)".

    The value is checked as given (no parsing of strings): the scene fields parse first, then call this.
    """
    if value is None:
        return None if nullable else ""
    if kind is bool:
        if _is_bool(value):
            return None
        return " (a number is not a bool)" if isinstance(value, (int, float, np.number)) else " (not a bool)"
    if kind is str:
        if not (isinstance(value, str) or (path and isinstance(value, os.PathLike))):
            return " (not a string)"
        if choices and value not in choices:
            return ""
        return None
    # numbers
    if _is_bool(value):
        return " (a bool is not a number)"
    if kind is int:
        if not isinstance(value, (int, np.integer)):
            return " (not an int)" if isinstance(value, (float, np.floating)) else " (not a number)"
        value = int(value)
        if not INT64_MIN <= value <= INT64_MAX:
            return " (beyond int64)"
    else:
        if not isinstance(value, (int, float, np.integer, np.floating)):
            return " (not a number)"
        try:
            value = float(value)
        except OverflowError:
            return " (beyond the float range)"
        if not math.isfinite(value):
            return " (not finite)"
    if choices and value not in choices:
        return ""
    ok_lo = value > low if open_low else value >= low
    ok_hi = value < high if open_high else value <= high
    return None if ok_lo and ok_hi else ""


@dataclasses.dataclass(frozen=True)
class Option:
    """The declaration of one solver option.

    Attributes:
        name: the field name of :class:`SolverOptions` and of every scene.
        default: the value used when not given (:data:`REQUIRED`: none, it must be given).
        kind: float, int, bool or str.
        low, high: inclusive bounds unless ``open_low``/``open_high``; ``choices`` for strings.
        nullable: None is allowed too (what None means is in the help).
        unit: SI unit ("" for dimensionless).
        help: one line for listings and documentation.
        scene: every scene exposes it as a field (False: Python API only).
        path: a str option that also takes an ``os.PathLike``.
        restart: the option may change when a run continues from a checkpoint (an end, a limit or an
            output interval); every other option and scene field must equal the checkpoint's.
    """

    name: str
    default: Any
    kind: type = float
    low: float = -np.inf
    high: float = np.inf
    open_low: bool = False
    open_high: bool = False
    choices: tuple = ()
    nullable: bool = False
    unit: str = ""
    help: str = ""
    scene: bool = True
    path: bool = False
    restart: bool = False

    def allowed(self, unit: bool = True) -> str:
        return allowed_text(self.kind, self.low, self.high, self.open_low, self.open_high, self.choices,
                            self.unit if unit else "", self.nullable)

    def problem(self, value) -> Optional[str]:
        """None if ``value`` is allowed, else the one-line message naming the option and its range."""
        reason = value_problem(self.kind, value, self.low, self.high, self.open_low, self.open_high, self.choices,
                               self.nullable, self.path)
        if reason is None:
            return None
        return f"{self.name} = {value!r} is outside the allowed range {self.allowed()}{reason}"


O = Option
#: The solver options, in the order of the :class:`SolverOptions` fields
DECLARATIONS = (
    O("t_end", REQUIRED, float, 0.0, np.inf, open_low=True, unit="s", help="end time", restart=True),
    O("method", "fe", str, choices=METHODS, help="discretisation"),
    O("dt_safety", 0.9, float, 0.0, 1.5, open_low=True,
      help="factor on the stable time step (above 1 is unstable by design)"),
    O("dt_fixed", None, float, 0.0, np.inf, open_low=True, nullable=True, unit="s",
      help="impose this time step (None: the stable one); the run stops if it exceeds the stable limit"),
    O("dt_floor_ratio", 1e-3, float, 0.0, 1.0, open_high=True,
      help="stop when dt falls below this fraction of the first step's dt", restart=True),
    O("hourglass", 0.1, float, 0.0, 0.5, help="hourglass coefficient qh of the FB control (0 = off)"),
    O("hourglass_form", "viscous", str, choices=HOURGLASS_FORMS,
      help="FB hourglass control: viscous (the paper's, LS-DYNA IHQ 1-3) or stiffness (IHQ 4-5, forces turned "
           "with the cell)"),
    O("integration", "reduced", str, choices=INTEGRATIONS,
      help="FE cells: one point with hourglass control (LS-DYNA ELFORM 1), or selectively reduced, eight "
           "deviatoric points and the mean dilatation, no hourglass control (ELFORM 2; about 10x the cost) "
           "for every cell (a scene may choose a region instead)"),
    O("bulk_quadratic", 1.5, float, 0.0, 10.0, help="quadratic bulk viscosity (LS-DYNA 1.5)"),
    O("bulk_linear", 0.06, float, 0.0, 1.0, help="linear bulk viscosity (LS-DYNA 0.06)"),
    O("check_corners", True, bool, help="stop when any corner Jacobian of a cell turns non-positive"),
    O("threads", 1, int, 1, 256, help="numba threads for the point loops (1 = serial kernel, direct scatter)",
      restart=True),
    O("reproducible_sums", False, bool,
      help="sum nodal forces and masses exactly on fixed grids (fecrk.exact_sum), so that a run gives the same "
           "bits on any number of ranks (as LS-DYNA's CONST = 1); costs a few percent", restart=True),
    O("energy_error_limit", 0.2, float, 0.0, np.inf, open_low=True,
      help="stop when the energy error exceeds this (checked every step after the first 20, and at the end)",
      restart=True),
    O("output_dir", None, str, nullable=True, scene=False, path=True,
      help="where history.csv, fields.xdmf, summary.json and checkpoints go (None: nowhere)", restart=True),
    O("history_interval", None, float, 0.0, np.inf, nullable=True, unit="s",
      help="history output interval (None: t_end / 400, 0: every step)", restart=True),
    O("field_interval", None, float, 0.0, np.inf, nullable=True, unit="s",
      help="XDMF field output interval (None: t_end / 10, 0: only at the end)", restart=True),
    O("checkpoint_interval", None, float, 0.0, np.inf, nullable=True, unit="s",
      help="simulated time between checkpoints (None: t_end / 10, so a kill loses at most a tenth of the "
           "run; 0: only at the end)", restart=True),
    O("progress_interval", 5.0, float, 0.0, np.inf, nullable=True, unit="s (wall)",
      help="wall seconds between progress lines (None or 0: silent)", restart=True),
    O("max_steps", 50_000_000, int, 1, np.inf, help="hard cap on the number of steps", restart=True),
    O("rk_support", 1.01, float, 1.0, 3.0, help="normalised RK support s (rk and coupled methods)"),
    O("rk_integration", "gauss", str, choices=RK_INTEGRATIONS,
      help="RK quadrature: the paper's one-point Gauss, variationally consistent (vci, serial only), or "
           "selective: eight Gauss rows per point with the mean dilatation and no hourglass control"),
    O("trigger_variable", "delta", str,
      help="coupled: the history variable (or pressure, von_mises) whose value converts a point"),
    O("trigger_threshold", 1.995, float, 0.0, np.inf, open_low=True,
      help="coupled: a point converts when the trigger variable reaches this (K&C delta: Eq. 30, <= 2)"),
    O("geometric_trigger", 0.1, float, 0.0, 1.0, open_high=True,
      help="coupled: an FE point also converts when its smallest corner Jacobian ratio (det J / reference det J "
           "over the 8 corners) falls below this (0 = off; fe and rk: no effect)"),
    O("spend", True, bool,
      help="rk/coupled: a degenerate RK point is spent (no stress, no step limit; its nodes fly on as particles) "
           "instead of stopping the run"),
    O("spent_min_jacobian", 0.05, float, 0.0, 1.0, open_high=True,
      help="rk/coupled: a point is spent when det F falls below this (and always at det F <= 0)"),
    O("spent_max_stretch", 4.0, float, 1.0, np.inf, open_low=True,
      help="rk/coupled: a point is spent when its largest principal stretch exceeds this"),
    O("blend_inner", 1.0, float, 0.0, 100.0, help="coupled: d1 of the ramp of R, a multiple of the largest support"),
    O("blend_outer", 2.0, float, 0.0, 100.0,
      help="coupled: d2 of the ramp of R (>= blend_inner), a multiple of the largest support"),
    O("blend_size", "largest", str, choices=("largest", "local"),
      help="coupled: the support that d1 and d2 multiply: the largest of the mesh, or each triggered point's "
           "own (s times the largest nodal spacing of its cell; for graded meshes)"),
    O("erosion", "none", str,
      help="fe: element erosion criterion: none, principal_strain (largest principal log strain), "
           "effective_strain (von Mises equivalent of the log strain) or a material history variable (e.g. "
           "delta); a point past erosion_limit at the end of a step is eroded (fecrk.erosion)"),
    O("erosion_limit", None, float, 0.0, np.inf, open_low=True, nullable=True,
      help="the erosion criterion's limit (needed when erosion is not none; delta: <= 2)"),
)
del O

#: name -> declaration
OPTIONS = {o.name: o for o in DECLARATIONS}
NAMES = tuple(OPTIONS)


# ---- cross-field checks: (fields read, the rule in words, check(values) -> message or None) -------
def _blend(values):
    if values["blend_outer"] < values["blend_inner"]:
        return (f"blend_outer = {values['blend_outer']!r} is outside the allowed range [blend_inner, 100] "
                f"(blend_inner = {values['blend_inner']!r})")
    return None


def _delta_threshold(values):
    if values["trigger_variable"] == "delta" and values["trigger_threshold"] > 2.0:
        return (f"trigger_threshold = {values['trigger_threshold']!r} is outside the allowed range (0, 2] "
                "with trigger_variable = 'delta' (delta = 2 lambda / (lambda + lambda_m) < 2: a higher "
                "threshold never fires)")
    return None


def _erosion(values):
    name = values["erosion"]
    if name == "none":
        return None
    if values["method"] != "fe":
        return (f"erosion = {name!r} is outside the allowed range {{none}} with method = {values['method']!r} "
                "(erosion is the fe method's remedy; rk and coupled spend degenerate points instead)")
    if values.get("erosion_limit") is None:
        return (f"erosion_limit = None is outside the allowed range (0, inf) with erosion = {name!r} "
                "(give the criterion's limit)")
    if name == "delta" and values["erosion_limit"] > 2.0:
        return (f"erosion_limit = {values['erosion_limit']!r} is outside the allowed range (0, 2] with erosion = "
                "'delta' (K&C delta < 2: a higher limit never erodes)")
    return None


CROSS_CHECKS = (
    (("blend_inner", "blend_outer"), "blend_outer >= blend_inner", _blend),
    (("trigger_variable", "trigger_threshold"), "trigger_threshold <= 2 with trigger_variable = delta",
     _delta_threshold),
    (("erosion", "method"), "erosion = none unless method = fe; erosion_limit given (delta: <= 2) when erosion is "
     "on", _erosion),
)


def problems(values: dict) -> list:
    """One-line messages for every value of ``values`` (option name -> value) that is not allowed.

    Names that are not options are ignored. A cross-field check runs when all its fields are present and
    individually allowed.
    """
    out, good = [], set()
    for name, value in values.items():
        if name in OPTIONS:
            message = OPTIONS[name].problem(value)
            if message is None:
                good.add(name)
            else:
                out.append(message)
    out.extend(cross_problems({k: values[k] for k in good}))
    return out


def cross_problems(values: dict) -> list:
    """The messages of the cross-field checks whose fields are all in ``values`` (and not None)."""
    out = []
    for fields, _, check in CROSS_CHECKS:
        if all(values.get(f) is not None for f in fields):
            message = check(values)
            if message:
                out.append(message)
    return out


#: The options that may change when a run continues from a checkpoint
RESTART_FIELDS = tuple(o.name for o in DECLARATIONS if o.restart)


def _same(a, b) -> bool:
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if _is_bool(a) != _is_bool(b):
        return False
    return a == b


def restart_problem(meta: dict, scene: str, config: Optional[dict], options: dict) -> Optional[str]:
    """None if a checkpoint with metadata ``meta`` may be continued by this run, else one line naming the
    first field that differs. Only :data:`RESTART_FIELDS` may differ; ``config`` is the scene's field
    values (None: compare the solver options only)."""
    allowed = ", ".join(n for n in RESTART_FIELDS if n != "output_dir")
    if meta.get("scene") != scene:
        return f"it is a checkpoint of scene {meta.get('scene')!r}, this run is scene {scene!r}"
    for label, stored, current in (("config", meta.get("config"), config), ("options", meta.get("options"), options)):
        if stored is None or current is None:
            continue
        for name in sorted(set(stored) | set(current)):
            if name in RESTART_FIELDS:
                continue
            if name not in stored or name not in current or not _same(stored.get(name), _plain(current.get(name))):
                return (f"{name} = {current.get(name, '(unset)')!r} differs from the checkpoint's "
                        f"{stored.get(name, '(unset)')!r} (only {allowed} may change on restart)")
    return None


def _plain(value):
    """A value as it reads back from the checkpoint's JSON (tuples become lists, numpy scalars numbers)."""
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    return value


def declarations(scene: Optional[bool] = None) -> tuple:
    """The declarations in field order; ``scene=True``: only those every scene exposes, False: API-only."""
    return tuple(o for o in DECLARATIONS if scene is None or o.scene == scene)


def describe(markdown: bool = False) -> str:
    """The declarations as a text (or Markdown) table for documentation."""
    header = ("option", "default", "allowed", "unit", "scene", "help")
    rows = []
    for o in DECLARATIONS:
        default = "required" if o.default is REQUIRED else repr(o.default)
        rows.append((o.name, default, o.allowed(unit=False), o.unit or "-", "yes" if o.scene else "API only", o.help))
    cross = [rule for _, rule, _ in CROSS_CHECKS]
    if markdown:
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join((f"`{r[0]}`",) + r[1:]) + " |" for r in rows]
        lines += ["", "Cross-field checks: " + "; ".join(cross) + "."]
        return "\n".join(lines)
    widths = [max(len(r[i]) for r in rows + [header]) for i in range(len(header) - 1)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)) + "  " + r[-1] for r in [header] + rows]
    return "\n".join(lines + ["cross-field checks: " + "; ".join(cross)])


# ---- the dataclass ------------------------------------------------------------------------------
def _validate(self) -> None:
    """Raise :class:`OptionError` (one line naming the field and its range) on the first bad value."""
    found = problems({name: getattr(self, name) for name in NAMES})
    if found:
        raise OptionError(found[0])


def _docstring() -> str:
    lines = ["Solver controls (SI units), generated from :data:`fecrk.options.DECLARATIONS`.",
             "", "Every field is validated before the first step (:meth:`validate`).", "", "Attributes:"]
    for o in DECLARATIONS:
        lines.append(f"    {o.name}: {o.help}; {o.allowed()}.")
    lines += ["", "Cross-field checks: " + "; ".join(rule for _, rule, _ in CROSS_CHECKS) + "."]
    return "\n".join(lines)


def _make_solver_options():
    fields, seen_default = [], False
    for o in DECLARATIONS:
        annotation = Optional[o.kind] if o.nullable else o.kind
        if o.default is REQUIRED:
            if seen_default:
                raise TypeError(f"required option {o.name} must come before the options with defaults")
            fields.append((o.name, annotation))
        else:
            seen_default = True
            fields.append((o.name, annotation, dataclasses.field(default=o.default)))
    cls = dataclasses.make_dataclass("SolverOptions", fields, namespace={"validate": _validate})
    cls.__module__ = __name__
    cls.__doc__ = _docstring()
    return cls


SolverOptions = _make_solver_options()

__all__ = ["OptionError", "SolverOptions", "Option", "DECLARATIONS", "OPTIONS", "NAMES", "METHODS",
           "RK_INTEGRATIONS", "REQUIRED", "CROSS_CHECKS", "declarations", "describe", "problems",
           "cross_problems", "allowed_text", "value_problem", "RESTART_FIELDS", "restart_problem"]
