#!/usr/bin/env bash
# Fetches, on the host, the wheels the image's builder stage installs with --no-index:
# every run-time dependency in pyproject.toml and the build backend (setuptools, wheel),
# as binary wheels for the image's interpreter, not the host's:
#
#   docker/wheels.sh [PYTHON_VERSION]     # default 3.11: Debian 12's python3 and python:3.11-slim
#
# into docker/wheels/ (git-ignored). The builder stage builds netsusp's own wheel from
# the source. Uses the host's pip and its configured index; cp311 manylinux (glibc <= 2.36,
# Debian 12's) wheels only, so nothing is compiled on the host for the wrong interpreter.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd -P)"
pyver="${1:-3.11}"
abi="cp${pyver/./}"
dest="${NETSUSP_WHEELS:-$root/docker/wheels}"
python="${PYTHON:-$root/.venv/bin/python}"
[ -x "$python" ] || python=python3
mkdir -p "$dest"
# written to $dest/requirements.txt (the builder's dependency layer) only when it changed:
# a rewritten file would invalidate that layer and reinstall numpy, scipy, ... each build
requirements="$(mktemp)"
trap 'rm -f "$requirements"' EXIT
# the dependency list has one source: pyproject.toml
"$python" - "$root/pyproject.toml" > "$requirements" <<'PY'
import sys
import tomllib

with open(sys.argv[1], "rb") as f:
    pyproject = tomllib.load(f)
print("\n".join([*pyproject["project"]["dependencies"], *pyproject["build-system"]["requires"]]))
PY
platforms=()
for glibc in 36 35 34 31 28 27 26 24 17 12 5; do
  platforms+=(--platform "manylinux_2_${glibc}_x86_64")
done
platforms+=(--platform manylinux2014_x86_64 --platform manylinux2010_x86_64
            --platform manylinux1_x86_64)
"$python" -m pip download --quiet --dest "$dest" --only-binary=:all: \
  --python-version "$pyver" --implementation cp --abi "$abi" --abi abi3 --abi none \
  "${platforms[@]}" -r "$requirements"
cmp -s "$requirements" "$dest/requirements.txt" || cp "$requirements" "$dest/requirements.txt"
echo "wheels.sh: $(ls "$dest"/*.whl | wc -l) wheels for CPython $pyver in $dest"
