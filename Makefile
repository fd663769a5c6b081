# The project's checks. `make test` is the README's test command and what CI runs.
export MUJOCO_GL ?= egl

.PHONY: test lint firmware-test pytest

test: lint firmware-test pytest

lint:
	ruff check .

firmware-test:
	$(MAKE) -C firmware test

pytest:
	python3 -m pytest -q
