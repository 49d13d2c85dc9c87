# mitsuba-hintegral: two commands for a fresh machine.
#   make demo   render the demo scene analytically and with Mitsuba's path tracer (hintegral demo)
#   make test   run the test suite
# Both create .venv (pinned by constraints.txt) and make sure Dr.Jit finds an LLVM >= 16.

PYTHON  ?= python3
VENV    := .venv
PY      := $(VENV)/bin/python
STAMP   := $(VENV)/.installed-stamp
# Every recipe that runs Dr.Jit goes through $(RUN): it finds (or installs) LLVM >= 16 first.
RUN     := DRJIT_LIBLLVM_PATH="$$(scripts/ensure_llvm.sh)" && export DRJIT_LIBLLVM_PATH &&

.PHONY: all test demo bench bench-steps references gallery inverse shadow-inverse device-check clean venv

all: test

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e '.[test,bench]'
	touch $@

venv: $(STAMP)

# Two pytest workers, a test file per worker (pytest-xdist): Dr.Jit compiles a process's kernels
# one at a time, and a fresh clone's run is mostly compiling. TEST_WORKERS=0 runs in one process.
TEST_WORKERS ?= 2
test: $(STAMP)
	@$(RUN) $(PY) -m pytest -q $(if $(filter 0,$(TEST_WORKERS)),,-n $(TEST_WORKERS) --dist loadfile)

demo: $(STAMP)
	@$(RUN) $(VENV)/bin/hintegral demo -o demo-out

bench: $(STAMP)
	@$(RUN) $(PY) benchmarks/run.py

# The renderer's speed step by step: the many-lights room for each commit of issue 10's renderer
# pass, timed interleaved in one run (benchmarks/results/steps.json, ~3 min).
STEPS ?= 51e7bc7 06c90d6 ac22f69 ad2401e 8ae9b56 84ee8cc 2d5e6b1 aaa2f18 5a45e16 4ceb4f2 98ec6b7
bench-steps: $(STAMP)
	@$(RUN) $(PY) benchmarks/steps_bench.py --commits $(STEPS)

clean:
	rm -rf $(VENV) build *.egg-info demo-out

# Regenerate the reference EXRs of tests/references/ with Mitsuba's path tracer (minutes).
references: $(STAMP)
	@$(RUN) $(PY) scripts/make_references.py

# The README gallery: every shipped scene analytic beside path-traced, error against spp (~0.5-2 min).
gallery: $(STAMP)
	@$(RUN) $(PY) scripts/gallery.py

# Inverse rendering: exponent, specular reflectance and light position recovered with Adam,
# hintegral's gradients against Mitsuba's Monte Carlo ones (docs/inverse_rendering.*, ~5 min).
inverse: $(STAMP)
	@$(RUN) $(PY) examples/inverse_rendering.py

# Inverse rendering from a shadow: an occluder's position and rotation recovered with Adam,
# shadows="exact"'s occluder derivatives against prb_projective (docs/shadow_inverse.*, ~5 min).
shadow-inverse: $(STAMP)
	@$(RUN) $(PY) examples/shadow_inverse.py

# On a machine with a GPU: the package in cuda_ad_rgb (kernel accuracy, every scene vs its reference).
device-check: $(STAMP)
	@$(RUN) $(PY) scripts/device_check.py --variant cuda_ad_rgb
