# Sourced by scripts/start and scripts/test after scripts/_venv.sh: installs a lock (every package
# at its pinned version, checked against its sha256), then the project itself from this checkout
# without touching the locked tree. Usage: install_locked requirements.txt
#
# The lock is the whole tree, so pip neither resolves (--no-deps) nor byte-compiles every
# installed package (--no-compile: Python compiles what is imported, once, scripts/_venv.sh); `pip check` then
# proves the installed tree consistent. An environment that already holds this lock and this
# pyproject.toml (a stamp in the environment, written after a complete install) is not
# installed again.
install_locked() {
    local stamp want
    stamp="$(python -c 'import sys; print(sys.prefix)')/.stewart-installed-$(basename "$1" .txt)"
    want=$(cat "$1" pyproject.toml | python -c 'import hashlib, sys; print(hashlib.sha256(sys.stdin.buffer.read()).hexdigest())')
    if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
        return 0
    fi
    rm -f "$stamp"
    python -m pip install --quiet --disable-pip-version-check --require-hashes --no-deps --no-compile -r "$1"
    python -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation --no-compile -e .
    python -m pip check --disable-pip-version-check >/dev/null || {
        python -m pip check --disable-pip-version-check >&2
        echo "the installed tree of $1 is inconsistent: refresh the lock with ./scripts/lock" >&2
        return 1
    }
    echo "$want" >"$stamp"
}
