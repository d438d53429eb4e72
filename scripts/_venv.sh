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
