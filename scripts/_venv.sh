# Sourced by scripts/*: make sure .venv exists with the project installed (extras in $1).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
PY="${PYTHON:-python3}"
if [ ! -x "$VENV/bin/python" ]; then
    echo "creating $VENV" >&2
    "$PY" -m venv "$VENV"
    "$VENV/bin/pip" install -q --upgrade pip >&2
fi
extras="${1:-}"
stamp="$VENV/.installed${extras:+-$extras}"
if [ ! -f "$stamp" ] || [ "$ROOT/pyproject.toml" -nt "$stamp" ]; then
    echo "installing companion${extras:+[$extras]} into $VENV" >&2
    "$VENV/bin/pip" install -q -e "$ROOT${extras:+[$extras]}" >&2
    touch "$stamp"
fi
export PATH="$VENV/bin:$PATH"
