# Sourced by scripts/start and scripts/test: use the active virtual environment, else the
# project's own .venv (created on first use), so nothing is installed into a system Python
# that refuses it (Debian/Ubuntu "externally managed environment").
if [ -z "${VIRTUAL_ENV:-}" ]; then
    if [ ! -x .venv/bin/python ]; then
        python3 -m venv .venv || {
            echo "cannot create .venv: install Python's venv module (Debian: apt-get install -y python3-venv)" >&2
            exit 2
        }
    fi
    # shellcheck disable=SC1091
    . .venv/bin/activate
fi
# Python caches the bytecode of what it imports (the install does not compile: --no-compile).
# A host that turns that off (PYTHONDONTWRITEBYTECODE, set in some images) would have every
# process compile every module it imports from source, each time: the tests start hundreds of
# them (consoles, their loop processes, emulators), and a console's start would take twice the CPU.
unset PYTHONDONTWRITEBYTECODE
