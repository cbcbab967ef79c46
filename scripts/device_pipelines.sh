#!/usr/bin/env bash
# `pipelines --device auto` on a machine that cannot fetch anything (the
# device machine: an NVIDIA GPU, its driver, Python 3.12, no Vulkan loader,
# no validation layer, no spirv-cross).
#
#   bash scripts/device_pipelines.sh prepare      here, with the package clients:
#       .device/wheels  the pinned Python dependencies as cp312 manylinux wheels (pip download)
#       .device/debs    libvulkan1 and the GL dispatch libraries the NVIDIA driver's Vulkan ICD
#                       loads (libglvnd0, libgl1, libglx0, libegl1, libopengl0, libgles2), then
#                       vulkan-validationlayers and spirv-cross (apt-get download)
#   bash scripts/device_pipelines.sh run OUT.json   there, with .device and the compiled
#       bindings himalaya_shaderc/compile/_native.abi3.so (abi3: built here, loads on 3.12) carried:
#       the loader goes into / (as the device notes say), the layer and spirv-cross into
#       .device/root; the wheels into .device/site (the package itself runs from the repo root);
#       then `pipelines --device auto --json` on
#       shaders/pipelines.toml into OUT.json, and the table on stderr.
set -euo pipefail
cd "$(dirname "$0")/.."
D=.device

case "${1:-}" in
prepare)
  mkdir -p "$D/wheels" "$D/debs"
  python3 -m pip download -q --disable-pip-version-check --only-binary=:all: --python-version 3.12 \
    --platform manylinux2014_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux_2_28_x86_64 \
    --implementation cp -d "$D/wheels" \
    $(grep -Ev '^(hypothesis|pytest|iniconfig|pluggy|pyinstrument|sortedcontainers|cmake|build|pyproject_hooks|setuptools)==' requirements.lock)
  (cd "$D/debs" && apt-get download libvulkan1 libglvnd0 libgl1 libglx0 libegl1 libopengl0 libgles2 \
     vulkan-validationlayers spirv-cross)
  du -sh "$D"
  ;;
run)
  out=${2:?usage: device_pipelines.sh run OUT.json}
  ls himalaya_shaderc/compile/_native*.so >/dev/null || { echo "carry himalaya_shaderc/compile/_native.abi3.so" >&2; exit 2; }
  # the loader and GL dispatch into / (the device notes say so); without libglvnd the NVIDIA ICD
  # does not load and vkCreateInstance answers VK_ERROR_INCOMPATIBLE_DRIVER
  for f in "$D"/debs/lib{vulkan1,glvnd0,gl1,glx0,egl1,opengl0,gles2}_*.deb; do dpkg -x "$f" /; done
  ldconfig
  mkdir -p "$D/root"
  for f in "$D"/debs/vulkan-validationlayers_*.deb "$D"/debs/spirv-cross_*.deb; do dpkg -x "$f" "$D/root"; done
  root=$(pwd)/$D/root
  export PATH="$root/usr/bin:$PATH"
  export LD_LIBRARY_PATH="$root/usr/lib/x86_64-linux-gnu${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
  export VK_LAYER_PATH="$root/usr/share/vulkan/explicit_layer.d"
  icd=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
  if [ -f "$icd" ] && [ -z "${VK_DRIVER_FILES:-}" ]; then export VK_DRIVER_FILES=$icd; fi
  egl=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json
  if [ -f "$egl" ] && [ -z "${__EGL_VENDOR_LIBRARY_FILENAMES:-}" ]; then export __EGL_VENDOR_LIBRARY_FILENAMES=$egl; fi
  # the wheels into a folder of their own, ahead of the image's packages on sys.path
  if [ ! -d "$D/site" ]; then
    python3 -m pip install -q --disable-pip-version-check --no-index --find-links "$D/wheels" --target "$D/site" \
      $(grep -Ev '^(hypothesis|pytest|iniconfig|pluggy|pyinstrument|sortedcontainers|cmake|build|pyproject_hooks|setuptools)==' requirements.lock)
  fi
  export PYTHONPATH="$(pwd)/$D/site:$(pwd)"
  rc=0
  python3 -m himalaya_shaderc pipelines shaders/pipelines.toml --device auto --cache-dir "$D/cache" \
    --json > "$out" || rc=$?
  python3 -m himalaya_shaderc pipelines shaders/pipelines.toml --device auto --cache-dir "$D/cache" \
    --force -v || true
  exit $rc
  ;;
*)
  echo "usage: $0 prepare | run OUT.json" >&2
  exit 2
  ;;
esac
