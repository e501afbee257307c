.PHONY: install test demo bench lock mutation

install:
	python3 -m venv .venv && .venv/bin/pip install -c constraints.txt -e .

test:
	bash scripts/test.sh

demo: install
	.venv/bin/magcal demo

bench:
	.venv/bin/python -m bench

# Mutation testing of the gates, the publication decision, signing and units (scripts/mutation.py;
# cosmic-ray from the test extra; about an hour on two cores, not run in CI).
mutation:
	.venv/bin/python scripts/mutation.py

# Refresh the constraints file from the current environment.
lock:
	.venv/bin/pip freeze --exclude-editable | grep -v '^-e ' > constraints.txt
