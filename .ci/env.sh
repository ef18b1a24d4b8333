# Create or reuse the project's virtual environment in .venv, then activate it.
# Sourced by .ci/run and .ci/demo; safe to source again (it only installs what changed).
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$repo/.venv"
stamp="$venv/.cropnerf-installed"
want="$(cat "$repo/pyproject.toml" | sha256sum | cut -d' ' -f1)"
if [ ! -x "$venv/bin/python" ]; then
    echo "[setup] creating $venv" >&2
    "${PYTHON:-python3}" -m venv "$venv"
fi
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
    echo "[setup] installing cropnerf-ns and its dependencies into $venv (first run takes a few minutes)" >&2
    # PyPI's torchvision only imports beside this torch build; it runs on CPU and GPU alike.
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check torch==2.14.1 torchvision==0.29.1
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -e "$repo[test]"
    echo "$want" > "$stamp"
fi
export PATH="$venv/bin:$PATH"
export VIRTUAL_ENV="$venv"
cd "$repo"
