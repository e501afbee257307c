#!/usr/bin/env bash
# Install what the tests need (Debian packages when run as root, the project with its test
# extras in .venv) and run the whole test suite. This is the README's test command; .ci/run
# calls it verbatim.
set -euo pipefail
cd "$(dirname "$0")/.."

# The real components some tests drive (tests/real_components.py): under CI=true a missing one
# fails those tests instead of skipping them, and this script stops before pytest when it cannot
# install them, saying which and why.
have_chromium() { command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1; }
have_postgresql() { command -v initdb >/dev/null 2>&1 || ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1; }
have_cc() { command -v cc >/dev/null 2>&1 || command -v gcc >/dev/null 2>&1 || command -v clang >/dev/null 2>&1; }
missing_components() {
    local m=()
    have_chromium || m+=(chromium)
    have_postgresql || m+=(postgresql)
    have_cc || m+=(gcc)
    echo "${m[@]}"
}
# apt-get with retries: a mirror that fails once must not leave the machine without the packages.
apt_retry() {
    local attempt
    for attempt in 1 2 3; do
        if "$@"; then return 0; fi
        echo "scripts/test.sh: '$*' failed (attempt $attempt of 3)" >&2
        [ $attempt = 3 ] || sleep $((attempt * 10))
    done
    return 1
}

need=$(missing_components)
# wrk, the load generator of `bench api` (its figures are wrk's; without it a slower Python
# generator stands in and the bench says so): installed with the others, never required.
command -v wrk >/dev/null 2>&1 || optional=wrk
if [ -n "$need${optional:-}" ] && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "installing Debian packages: $need ${optional:-}"
    # shellcheck disable=SC2086  # $need is a list of package names
    if apt_retry apt-get update -qq \
        && apt_retry env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $need >/dev/null; then
        # shellcheck disable=SC2086
        [ -z "${optional:-}" ] || env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $optional >/dev/null \
            || echo "scripts/test.sh: $optional not installed (optional: bench api falls back to its Python generator)" >&2
        :
    else
        echo "scripts/test.sh: could not install the Debian packages: $need" >&2
    fi
    need=$(missing_components)
fi
if [ -n "$need" ]; then
    case "${CI:-}" in
        1|true|TRUE|True|yes|on)
            echo "scripts/test.sh: CI=true and these real components are missing: $need." >&2
            echo "  The Chromium, PostgreSQL and C-compiler tests would not run; install them (as root this" >&2
            echo "  script runs apt-get install $need) or check the package mirror." >&2
            exit 1 ;;
        *)
            echo "scripts/test.sh: not installed: $need — the tests that need them will be skipped" \
                 "(run as root to install them; under CI=true they fail)" >&2 ;;
    esac
fi

PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip >/dev/null
# pip byte-compiles what it installs: where PYTHONDONTWRITEBYTECODE is set (it is on this kind of
# machine), Python never writes a .pyc itself, and every magcal subprocess of the tests would
# compile Prefect, pandas and FastAPI from source again (`magcal trials` 3.9 s instead of 1.7 s).
.venv/bin/python -m pip install -q -c constraints.txt -e '.[test]' --config-settings editable_mode=compat

export PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS=${PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS:-90}
export PREFECT_SERVER_ANALYTICS_ENABLED=false DO_NOT_TRACK=1
# Two cores shared by test subprocesses: one BLAS thread each avoids oversubscription.
export OPENBLAS_NUM_THREADS=${OPENBLAS_NUM_THREADS:-1}
export PREFECT_HOME=${PREFECT_HOME:-$(mktemp -d)/prefect}

# The layers of the README's layout table (import-linter contracts in pyproject.toml): a broken
# contract fails the run before the tests.
.venv/bin/lint-imports

# MAGCAL_TEST_WORKERS=N runs the whole suite (no arguments) on N pytest-xdist workers, each test
# file whole on one worker (its module fixtures start once, its tests keep their order). The
# default is one process: measured beside other sessions on two cores, two workers were not
# faster (tests/reports: 183 s on two workers, 117 s in one process). With arguments (one file,
# -k …) pytest runs as asked, in one process.
workers=()
if [ $# = 0 ] && [ "${MAGCAL_TEST_WORKERS:-0}" != 0 ]; then
    workers=(-n "$MAGCAL_TEST_WORKERS" --dist loadfile)
fi
set +e
.venv/bin/python -m pytest "${workers[@]}" "$@"
rc=$?
set -e
if [ $rc = 5 ]; then
    echo "pytest collected no tests: that is a failure" >&2
    exit 1
fi
# The whole suite (no arguments) also runs every benchmark at its smoke size: a benchmark that
# no longer runs fails CI here, not at the next measurement (about 3.5 minutes on two cores).
if [ $# = 0 ]; then
    set +e
    .venv/bin/python -m bench --quick
    bench_rc=$?
    set -e
    if [ $bench_rc != 0 ]; then
        echo "scripts/test.sh: python -m bench --quick failed (exit $bench_rc)" >&2
        [ $rc != 0 ] || rc=$bench_rc
    fi
fi
exit $rc
