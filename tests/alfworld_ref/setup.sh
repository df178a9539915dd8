#!/usr/bin/env bash
# Install the real alfworld==0.4.2 text engine into $(repo)/.cache/alfworld-venv.
# Idempotent: a stamp file records a hash of requirements.txt, the recipe number below and the
# Python version; when it matches (and the engine imports), nothing is done. Needs only PyPI (plus a C/C++ toolchain and
# cmake, present on this machine kind, to build fast-downward-textworld and jericho).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
venv="${ALFWORLD_VENV:-$repo/.cache/alfworld-venv}"
req="$here/requirements.txt"
stamp="$venv/.askloop-stamp"
python="${ALFWORLD_PYTHON:-${PYTHON:-python3}}"

# bump when the way of installing changes (a change of requirements.txt reinstalls by itself)
recipe=1
want="recipe-$recipe $(sha256sum < "$req" | cut -d' ' -f1) $("$python" -c 'import sys; print("%d.%d.%d" % sys.version_info[:3])')"

check() {
    "$venv/bin/python" - <<'PY'
import textworld, textworld.envs.pddl.pddl as p
from alfworld.agents.environment.alfred_tw_env import AlfredDemangler, AlfredInfos
import alfworld.info
assert not p.fast_downward_missing, "fast_downward missing"
assert alfworld.info.__version__ == "0.4.2", alfworld.info.__version__
PY
}

# one installer at a time (make alfworld-ref and the test fixture may both call this)
mkdir -p "$(dirname "$venv")"
exec 9>"$venv.lock"
flock 9

if [[ -f "$stamp" && "$(cat "$stamp")" == "$want" ]] && check 2>/dev/null; then
    echo "alfworld-ref: up to date ($venv)"
    exit 0
fi

start=$(date +%s)
echo "alfworld-ref: installing alfworld==0.4.2 into $venv (about 1.5 min on 2 cores)"
rm -rf "$venv"
mkdir -p "$(dirname "$venv")"
"$python" -m venv "$venv"
log="$venv/install.log"
# --no-deps: requirements.txt is the complete list the text engine imports.
if ! { "$venv/bin/python" -m pip install --disable-pip-version-check --upgrade pip &&
       "$venv/bin/python" -m pip install --disable-pip-version-check --no-deps -r "$req"; } >"$log" 2>&1; then
    tail -n 60 "$log"
    echo "alfworld-ref: pip install failed (full log: $log)" >&2
    exit 1
fi
check
echo "$want" > "$stamp"
echo "alfworld-ref: installed in $(( $(date +%s) - start )) s"
