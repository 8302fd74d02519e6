#!/usr/bin/env bash
# Fill numba's kernel cache before the tests, in two processes at once (one per core), so that later
# processes, MPI ranks included, load the kernels instead of compiling them:
#   1. the FE loop (wave-bar), then trusses and loads (a coarse slab, fe, 0.2 ms), the contact kernels and the
#      selectively integrated cell (wave-bar, integration = selective);
#   2. the RK kernels alone (scripts/warmup_rk.py: a free block, so method = rk leaves no FE point), then,
#      once process 1 has cached the FE loop, K&C and the coupling (a tiny coupled uuc run past the peak,
#      with the trigger at delta = 1, so points convert at the peak), and the same with selective RK points.
# Usage: scripts/warmup.sh PYTHON OUTDIR
set -u
PY=${1:-.venv/bin/python}
OUT=${2:-out/warmup}
HERE=$(cd "$(dirname "$0")" && pwd)
mkdir -p "$OUT"
rm -f "$OUT/fe-loop.cached"
( "$PY" -m fecrk.cli run wave-bar --out "$OUT/fe" --overwrite --set cells=20 --set progress_interval=0 &&
  touch "$OUT/fe-loop.cached" &&
  "$PY" -m fecrk.cli run slab-blast --out "$OUT/slab" --overwrite --set cells_xy=16 --set cells_z=4 \
      --set method=fe --set t_end=2e-4 --set progress_interval=0 &&
  "$PY" -c "import sys; sys.path.insert(0, 'demos'); import contact_bar_wall as d; d.run(0.5, '$OUT/contact')" &&
  "$PY" -m fecrk.cli run wave-bar --out "$OUT/selective" --overwrite --set cells=10 --set integration=selective \
      --set progress_interval=0
) > "$OUT.fe.log" 2>&1 &
fe=$!
( "$PY" "$HERE/warmup_rk.py" &&
  # wait for process 1's FE loop (or its end, if it failed) instead of compiling the FE loop a second time
  while [ ! -e "$OUT/fe-loop.cached" ] && kill -0 $fe 2>/dev/null; do sleep 1; done &&
  "$PY" -m fecrk.cli run uuc --out "$OUT/kcc" --overwrite --set cells=4 --set final_strain=0.006 \
      --set trigger_threshold=1.0 --set progress_interval=0 &&
  "$PY" -m fecrk.cli run uuc --out "$OUT/kcc-selective" --overwrite --set cells=4 --set final_strain=0.006 \
      --set trigger_threshold=1.0 --set rk_integration=selective --set hourglass=0 --set progress_interval=0
) > "$OUT.kcc.log" 2>&1 &
kcc=$!
status=0
wait $fe || { echo "warm-up (wave-bar, slab, contact) failed: $OUT.fe.log"; status=1; }
wait $kcc || { echo "warm-up (RK, uuc) failed: $OUT.kcc.log"; status=1; }
exit $status
