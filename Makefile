# One command each: `make setup`, `make test`, `make demo`.
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
PACKAGES := tvf_perception tvf_sim_bridge tvf_executor tvf_planner
SETUP_STAMP := $(VENV)/.setup-done

.PHONY: setup test lint demo bench clean-ws

setup: $(SETUP_STAMP)

# Rebuilt only when the pins or a package's metadata change, so `make setup` is idempotent.
$(SETUP_STAMP): requirements.txt $(foreach p,$(PACKAGES),$(p)/setup.py $(p)/package.xml)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.txt
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation \
		--config-settings editable_mode=compat \
		$(foreach p,$(PACKAGES),-e ./$(p))
	touch $@

test: setup
	$(PY) -m pytest tests

lint: setup
	$(PY) -m flake8 $(PACKAGES) tests bench

demo: setup
	$(VENV)/bin/tvf-demo

clean-ws:
	rm -rf ros2_ws/build ros2_ws/install ros2_ws/log
