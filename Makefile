.PHONY: install test demo bench lock

install:
	python3 -m venv .venv && .venv/bin/pip install -c constraints.txt -e .

test:
	bash scripts/test.sh

demo: install
	.venv/bin/magcal demo

bench:
	.venv/bin/python -m bench

# Refresh the constraints file from the current environment.
lock:
	.venv/bin/pip freeze --exclude-editable | grep -v '^-e ' > constraints.txt
