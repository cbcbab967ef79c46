#!/usr/bin/env bash
# Sets up a fresh Debian 12 machine for himalaya-shaderc: Debian packages
# (glslang, spirv-tools, spirv-cross, ninja, glslc, CMake 3.25 (tests/test_cmake.py
# runs it beside the pinned cmake wheel), redis, Vulkan loader, validation layer,
# Mesa 25 lavapipe from bookworm-backports) and a virtual environment in .venv
# with the pinned Python dependencies.
# Idempotent: a second run installs nothing new and is fast.
set -euo pipefail
cd "$(dirname "$0")/.."
export DEBIAN_FRONTEND=noninteractive

SUDO=""
if [ "$(id -u)" != 0 ]; then SUDO="sudo"; fi

APT_PKGS=(glslang-tools spirv-tools spirv-cross glslc ninja-build cmake redis-server g++ time
          libvulkan1 vulkan-tools vulkan-validationlayers python3-venv python3-dev)
BACKPORTS_LIST=/etc/apt/sources.list.d/himalaya-shaderc-backports.sources

# The backports suite is derived from the machine's own Debian entry, so no
# mirror host name is written anywhere.
add_backports() {
  [ -f "$BACKPORTS_LIST" ] && return 0
  local entry
  entry=$(python3 scripts/derive_backports.py) || {
    echo "setup: could not derive a bookworm-backports entry from the apt sources" >&2
    return 1
  }
  printf '%s\n' "$entry" | $SUDO tee "$BACKPORTS_LIST" >/dev/null
  NEED_UPDATE=1
}

have_all_pkgs() {
  dpkg-query -W -f='${Status}\n' "${APT_PKGS[@]}" 2>/dev/null | grep -vc "install ok installed" | grep -qx 0
}

mesa_is_backports() {
  dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null | grep -q bpo
}

NEED_UPDATE=0
add_backports
if [ "$NEED_UPDATE" = 1 ] || ! have_all_pkgs || ! mesa_is_backports; then
  # (another apt-get, e.g. unattended-upgrades, may hold the lock: wait for it)
  $SUDO bash scripts/apt-get-waiting update -qq
  $SUDO bash scripts/apt-get-waiting install -y -qq --no-install-recommends "${APT_PKGS[@]}" >/dev/null
  $SUDO bash scripts/apt-get-waiting install -y -qq --no-install-recommends -t bookworm-backports \
    mesa-vulkan-drivers >/dev/null
fi

# Python environment: pinned versions, reinstalled only when the pins or the
# bindings' sources change. The package is installed editable in setuptools'
# "compat" mode: a plain path entry in a .pth file (no import finder to run
# at every start-up), with the compiled cffi bindings
# (himalaya_shaderc/compile/_native*.so, from native/ffibuild.py) built in
# place. Edits to Python files take effect at once; after an edit to
# native/ffibuild.py, native/spvopt.cpp or native/parse.cpp, run this script again.
# The interpreter is one every user can run (scripts/venv-python says why
# and which); a venv made from another one is made again.
PYTHON=$(bash scripts/venv-python)
stamp=.venv/.requirements.sha
want=$( (readlink -f "$PYTHON"; cat requirements.lock pyproject.toml setup.py himalaya_shaderc/compile/native/ffibuild.py \
       himalaya_shaderc/compile/native/spvopt.cpp himalaya_shaderc/compile/native/parse.cpp) | sha256sum | cut -d' ' -f1)
if [ ! -x .venv/bin/python ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ] \
   || ! ls himalaya_shaderc/compile/_native*.so >/dev/null 2>&1; then
  "$PYTHON" -m venv --clear .venv
  .venv/bin/python -m pip install -q --disable-pip-version-check -r requirements.lock
  .venv/bin/python -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation \
    --config-settings editable_mode=compat -e .
  echo "$want" > "$stamp"
fi
echo "setup: himalaya-shaderc is installed editable in .venv, in setuptools' compat mode (a path in a .pth," \
     "no import finder), with its compiled bindings built in place; rerun this script after editing" \
     "himalaya_shaderc/compile/native/"
# Bytecode for the package (an editable install gets none from pip, and
# PYTHONDONTWRITEBYTECODE keeps Python from writing it): every command
# would otherwise compile its modules from source at start-up.
.venv/bin/python -m compileall -q himalaya_shaderc > /dev/null
