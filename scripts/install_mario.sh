#!/usr/bin/env bash
# Install the NES emulator for the Mario domain into PYTHON's environment.
#
#   scripts/install_mario.sh PYTHON        e.g. scripts/install_mario.sh .venv/bin/python
#
# gym-super-mario-bros 9.1.0 and nes-py 9.0.1 declare Requires-Python >= 3.13 but work on
# 3.11. They are installed with --ignore-requires-python, --no-build-isolation (nes-py is a
# C++/Cython sdist, built with the environment's own numpy) and --no-deps: their runtime
# deps are gymnasium, numpy and tqdm (already project deps) and pyglet<=1.5.21, which is only
# imported for render_mode="human" and is NOT installed. torch / gymnasium / numpy versions
# are checked before and after and must not change.
# Idempotent: does nothing if both packages already import. Needs g++ and cmake >= 3.21
# (installed from PyPI as `cmake`/`ninja` wheels if missing).
set -euo pipefail

PY="${1:-}"
if [[ -z "$PY" ]]; then
    echo "usage: $0 PYTHON" >&2
    exit 2
fi
if ! "$PY" -c 'import sys' 2>/dev/null; then
    echo "install_mario: '$PY' is not a working Python interpreter" >&2
    exit 2
fi

NES_PY_VERSION="9.0.1"
SMB_VERSION="9.1.0"
CYTHON_PIN="Cython==3.3.2"
SKBUILD_PIN="scikit-build-core==1.2.0"

check_import() {
    "$PY" - <<PYEOF 2>/dev/null
import importlib.metadata as md
import nes_py._native, gym_super_mario_bros  # noqa: F401
assert md.version("nes_py") == "$NES_PY_VERSION", md.version("nes_py")
assert md.version("gym_super_mario_bros") == "$SMB_VERSION", md.version("gym_super_mario_bros")
PYEOF
}

if check_import; then
    echo "install_mario: nes-py $NES_PY_VERSION and gym-super-mario-bros $SMB_VERSION already installed for $PY"
    exit 0
fi

versions() {
    "$PY" - <<'PYEOF'
import importlib.metadata as md
out = []
for p in ("torch", "gymnasium", "numpy"):
    try:
        out.append(f"{p}=={md.version(p)}")
    except md.PackageNotFoundError:
        out.append(f"{p}=absent")
print(" ".join(out))
PYEOF
}
BEFORE="$(versions)"

fail() {
    echo "install_mario: FAILED: $*" >&2
    exit 1
}

command -v g++ >/dev/null 2>&1 || command -v c++ >/dev/null 2>&1 \
    || fail "no C++ compiler (g++) found; install one (e.g. apt-get install g++)"
"$PY" -c 'import numpy' 2>/dev/null || fail "numpy is not installed in $PY's environment"

PIP=("$PY" -m pip install --disable-pip-version-check)
"${PIP[@]}" "$CYTHON_PIN" "$SKBUILD_PIN" || fail "could not install the build tools $CYTHON_PIN $SKBUILD_PIN"

need_cmake=1
if command -v cmake >/dev/null 2>&1; then
    v="$(cmake --version | head -n1 | awk '{print $3}')"
    if [[ "$(printf '%s\n' 3.21 "$v" | sort -V | head -n1)" == "3.21" ]]; then need_cmake=0; fi
fi
if [[ $need_cmake -eq 1 ]]; then
    "${PIP[@]}" "cmake>=3.21" ninja || fail "cmake >= 3.21 not found and could not be installed from PyPI"
fi

"${PIP[@]}" --no-deps --ignore-requires-python --no-build-isolation \
    "nes-py==$NES_PY_VERSION" "gym-super-mario-bros==$SMB_VERSION" \
    || fail "pip could not build/install nes-py==$NES_PY_VERSION gym-super-mario-bros==$SMB_VERSION"

check_import || fail "installed, but 'import nes_py._native, gym_super_mario_bros' fails in $PY"

AFTER="$(versions)"
if [[ "$BEFORE" != "$AFTER" ]]; then
    fail "core versions changed: before [$BEFORE] after [$AFTER]"
fi
"$PY" - <<'PYEOF' || fail "the emulator does not start"
from gym_super_mario_bros import SuperMarioBrosEnv
env = SuperMarioBrosEnv(target=(1, 1))
env.reset()
env.close()
PYEOF
echo "install_mario: installed nes-py $NES_PY_VERSION and gym-super-mario-bros $SMB_VERSION for $PY ($AFTER)"
