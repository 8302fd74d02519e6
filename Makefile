# fecrk: two commands do everything on a fresh Debian 12 machine.
#   make demo   set up (Debian packages, .venv, pip install -e .), then run the default scene
#   make test   same set-up, then the test suite (serial, plus mpirun -n 2 cases)
PY := .venv/bin/python
DEMO_SCENE ?= uuc
DEMO_OUT ?= out/demo

.PHONY: setup demo test bench clean-cache

setup:
	@bash scripts/setup.sh

demo: setup
	$(PY) -m fecrk.cli run $(DEMO_SCENE) --out $(DEMO_OUT)
	@echo "demo outputs: $(DEMO_OUT)/ (load_deflection.png, conversion.png, history.csv, fields.xdmf and particles.pvd for ParaView, summary.json)"

# Warm the numba cache in one process first, so parallel ranks do not all compile
test: setup
	$(PY) -m fecrk.cli run wave-bar --out out/warmup --set cells=20 --set progress_interval=0 > /dev/null
	$(PY) -m pytest -q tests

bench: setup
	$(PY) -m fecrk.cli bench fe --json

# Numba's cache does not track edits in other modules: clear it after editing a material
clean-cache:
	find fecrk meshes -name '*.nbi' -o -name '*.nbc' | xargs -r rm -f
