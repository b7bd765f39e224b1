# Sourced by scripts/run and scripts/test: create or reuse .venv and install the project into it.
# Reinstalls only when pyproject.toml changed, so the second call costs nothing.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/.venv"
py="${PYTHON:-python3}"
if [ ! -x "$venv/bin/python" ]; then
  echo "blimp: creating virtual environment in $venv" >&2
  "$py" -m venv "$venv"
fi
stamp="$venv/.blimp-installed"
want="$(sha256sum "$root/pyproject.toml" | cut -d' ' -f1)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  echo "blimp: installing the project and its dependencies (first run only)" >&2
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -e "$root[test,plot]"
  "$venv/bin/rerun" analytics disable >/dev/null 2>&1 || true
  echo "$want" > "$stamp"
fi
export PATH="$venv/bin:$PATH"
cd "$root"
