# Sourced by scripts/start and scripts/test after scripts/_venv.sh: installs a lock (every package
# at its pinned version, checked against its sha256), then the project itself from this checkout
# without touching the locked tree. Usage: install_locked requirements.txt
install_locked() {
    python -m pip install --quiet --disable-pip-version-check --require-hashes -r "$1"
    python -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
}
