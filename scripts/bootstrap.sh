#!/usr/bin/env bash
# One entry point for a fresh machine: find Python >= 3.12, make .venv, install the project,
# then run the requested job.  Usage: bash scripts/bootstrap.sh {demo|test|shell} [args...]
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${GT_VENV:-.venv}"

find_python() {
  local cand v
  for cand in python3.12 python3.13 python3.14 python3; do
    if command -v "$cand" >/dev/null 2>&1 && "$cand" -c 'import sys; sys.exit(sys.version_info < (3, 12))' 2>/dev/null; then
      command -v "$cand"; return 0
    fi
  done
  if command -v pyenv >/dev/null 2>&1; then
    for v in $(pyenv versions --bare 2>/dev/null | grep -E '^3\.(1[2-9])(\.[0-9]+)?$' | sort -V); do
      if PYENV_VERSION="$v" pyenv which python >/dev/null 2>&1; then
        PYENV_VERSION="$v" pyenv which python; return 0
      fi
    done
  fi
  return 1
}

# The first install needs several GB (PyPI's torch for Linux is a CUDA build, about 5 GB in the
# venv, plus pip's cache): say so before starting instead of failing half-way on a full disk.
check_free_space() {
  local need_gb="${GT_MIN_FREE_GB:-8}" dir free_kb
  dir="$(dirname "$VENV")"; mkdir -p "$dir"
  free_kb="$(df -Pk "$dir" | awk 'NR == 2 {print $4}')"
  if [ -n "$free_kb" ] && [ "$free_kb" -lt $((need_gb * 1024 * 1024)) ]; then
    echo "error: $((free_kb / 1024)) MB free under $dir; installing needs about ${need_gb} GB" \
      "(set GT_MIN_FREE_GB to change the check). Free some space and rerun." >&2
    exit 1
  fi
}

STAMP="$VENV/.installed-$(cat pyproject.toml | sha1sum | cut -c1-12)"
[ -f "$STAMP" ] || check_free_space

if [ ! -x "$VENV/bin/python" ]; then
  PY="$(find_python)" || { echo "error: Python >= 3.12 not found (LeRobot 0.6 needs it). Install it, e.g. 'pyenv install 3.12'." >&2; exit 1; }
  echo "[setup] creating $VENV with $PY"
  "$PY" -m venv "$VENV"
fi
if [ ! -f "$STAMP" ]; then
  echo "[setup] installing the project and its dependencies (first time: several minutes)"
  "$VENV/bin/python" -m pip install -q --upgrade pip
  "$VENV/bin/python" -m pip install -q -e ".[dev]"
  rm -f "$VENV"/.installed-*; touch "$STAMP"
fi
export PATH="$PWD/$VENV/bin:$PATH"
export HF_HUB_OFFLINE="${HF_HUB_OFFLINE:-1}"

job="${1:-demo}"; shift || true
case "$job" in
  demo) exec graph-transporter demo "$@" ;;
  # One pytest-xdist worker per logical core, at most 4 (the suite then takes about two thirds
  # of its one-process time on 2 cores); a later -n given here wins, e.g. -n 0 for one process.
  test) exec python -m pytest -q -n logical --maxprocesses=4 "$@" ;;
  shell) exec "${SHELL:-bash}" ;;
  *) echo "usage: bash scripts/bootstrap.sh {demo|test|shell} [args...]" >&2; exit 2 ;;
esac
