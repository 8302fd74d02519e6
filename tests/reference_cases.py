"""Small scene runs whose final history rows are stored in data/reference_rows.json.

Each case is a scene with a few fields set; ``run_case`` returns the last history row (every
column, by name) and the summary values that a refactor must not change.
"""
import numpy as np

from fecrk import io
from fecrk.run import run_scene

QUIET = {"progress_interval": 0}

#: name -> (scene, fields, tolerance class): "elastic" rows must agree to 1e-12 relative,
#: "kcc" runs (K&C, conversion) in conversion counts exactly and in peaks to 1e-9
CASES = {
    "wave-bar-fe": ("wave-bar", {"cells": 40}, "elastic"),
    "wave-bar-rk": ("wave-bar", {"cells": 40, "method": "rk"}, "elastic"),
    "wave-bar-rk-s1.6": ("wave-bar", {"cells": 24, "method": "rk", "rk_support": 1.6}, "elastic"),
    "wave-bar-coupled": ("wave-bar", {"cells": 40, "method": "coupled", "trigger_variable": "pressure",
                                      "trigger_threshold": 1e5}, "elastic"),
    "hourglass-cube": ("hourglass-cube", {"cells": 6}, "elastic"),
    "hourglass-cube-off": ("hourglass-cube", {"cells": 6, "hourglass": 0.0, "check_corners": False}, "elastic"),
    "shear-block": ("shear-block", {"cells": 8, "final_strain": 0.3}, "elastic"),
    "shear-block-rk": ("shear-block", {"cells": 8, "final_strain": 0.3, "method": "rk", "rk_support": 2.0},
                       "elastic"),
    "uuc-coupled": ("uuc", {"method": "coupled"}, "kcc"),
    "uuc-coupled-frictionless": ("uuc", {"cells": 4, "ends": "frictionless"}, "kcc"),
    "txc-rk": ("txc", {"method": "rk", "axial_cells": 4, "confinement": 20.7e6}, "kcc"),
}

SUMMARY_KEYS = ("steps", "t_end", "energy_error", "rk_points", "points_converted", "peak_ratio", "peak_load",
                "deflection_at_peak", "peak_stress_difference", "status")


def run_case(name, output_dir):
    scene, fields, _ = CASES[name]
    solver, result = run_scene(scene, dict(fields, **QUIET), output_dir=output_dir)
    h = io.read_history(output_dir + "/history.csv")
    row = {k: float(np.asarray(v)[-1]) for k, v in h.items()}
    s = result.summary
    summary = {k: s[k] for k in SUMMARY_KEYS if k in s and s[k] is not None}
    return {"row": row, "summary": summary}
