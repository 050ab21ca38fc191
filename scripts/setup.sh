#!/usr/bin/env bash
# Create or update the project's environment (.venv) from nothing.
#
# 1. find a Python >= 3.12 (MARKERLESS_PYTHON, then python3.x on PATH, then pyenv's and
#    uv's installed interpreters, active or not);
# 2. find uv (on PATH, or install it into .tools/uv with that Python's pip);
# 3. `uv sync --frozen` against the committed uv.lock.
# Prints what is missing and exits 1 when no suitable Python exists.
set -euo pipefail
cd "$(dirname "$0")/.."

ok_python() {  # $1: interpreter path; true when it runs and is >= 3.12
    [ -n "$1" ] && [ -x "$1" ] && "$1" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 12) else 1)' >/dev/null 2>&1
}

find_python() {
    local c
    if [ -n "${MARKERLESS_PYTHON:-}" ]; then
        if ok_python "$MARKERLESS_PYTHON"; then echo "$MARKERLESS_PYTHON"; return 0; fi
        echo "setup: MARKERLESS_PYTHON=$MARKERLESS_PYTHON is not a Python >= 3.12" >&2; return 1
    fi
    for c in python3.13 python3.12 python3.14 python3 python; do
        c=$(command -v "$c" 2>/dev/null || true)
        # pyenv shims of inactive versions fail to run; ok_python filters them out
        if ok_python "$c"; then echo "$c"; return 0; fi
    done
    local roots=()
    if command -v pyenv >/dev/null 2>&1; then roots+=("$(pyenv root)/versions"); fi
    roots+=("${PYENV_ROOT:-$HOME/.pyenv}/versions" "$HOME/.local/share/uv/python" /usr/local/bin /usr/bin /opt/python*)
    for r in "${roots[@]}"; do
        for c in "$r"/*3.1[2-9]*/bin/python3 "$r"/python3.1[2-9]; do
            if ok_python "$c"; then echo "$c"; return 0; fi
        done
    done
    return 1
}

PY=$(find_python) || {
    cat >&2 <<MSG
setup: no Python >= 3.12 found (mrcal's wheels need it).
Install one, for example:  pyenv install 3.12   or   apt-get install python3.12 python3.12-venv
or point at one with:       MARKERLESS_PYTHON=/path/to/python3.12 make test
MSG
    exit 1
}

UV=""
if command -v uv >/dev/null 2>&1 && uv --version >/dev/null 2>&1; then
    UV=$(command -v uv)
elif [ -x .tools/uv/bin/uv ]; then
    UV=.tools/uv/bin/uv
else
    echo "setup: installing uv into .tools/uv (with $PY)" >&2
    "$PY" -m venv .tools/uv
    .tools/uv/bin/python -m pip install --quiet --disable-pip-version-check uv
    UV=.tools/uv/bin/uv
fi

echo "setup: $("$PY" --version) at $PY; $("$UV" --version)" >&2
export UV_PYTHON="$PY"
# use the system trust store (corporate proxies, distro CA bundles)
export UV_NATIVE_TLS="${UV_NATIVE_TLS:-1}"
# bytecode compiled at install: with PYTHONDONTWRITEBYTECODE set (as on some CI machines) every
# process would otherwise recompile scipy, OpenCV and torch from source when it imports them
"$UV" sync --frozen --quiet --compile-bytecode
