# Two commands: `make repro` (set up, then run the pipeline) and `make test` (set up, then test).
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: setup repro test bench clean-venv ablations

setup: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	@# open3d links against libusb at import time; install it where it is missing (root, Debian).
	@if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0.so.0; then \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0; \
	fi
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	@# constraints.txt: the exact versions dvc.lock was made with (README, "Reproducibility").
	$(PY) -m pip install -q -c constraints.txt -e '.[test]'
	touch $(STAMP)

repro: setup
	PATH="$(CURDIR)/$(VENV)/bin:$$PATH" $(VENV)/bin/dvc repro

test: setup
	$(PY) -m pytest -q

bench: setup
	$(PY) benchmarks/run_all.py

clean-venv:
	rm -rf $(VENV)

# The ablation queue (README, "Ablations"): queue, run and collect into reports/ablations.json.
ablations: setup
	PATH="$(CURDIR)/$(VENV)/bin:$$PATH" $(PY) ablations/run.py
