#!/usr/bin/env bash
# Films ../shared/data/gltf-rigged-figure (Khronos "RiggedFigure", CC BY 4.0) into a monocular
# avatar dataset with `vksplat avatar make-dataset` (a CPU rasteriser: shaded, a checker fixed to
# the surface, masks, poses, held-out views and novel poses). The dataset carries the model's
# attribution in ATTRIBUTION.txt. Usage: tools/make-avatar-dataset.sh OUT [more make-dataset options]
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:?usage: tools/make-avatar-dataset.sh OUT [options]}
shift
rig=${VKSPLAT_DATA:-../shared/data}/gltf-rigged-figure/RiggedFigure.gltf
credit='"Rigged Figure" (c) 2017 Cesium, licensed CC BY 4.0 (https://creativecommons.org/licenses/by/4.0/), from KhronosGroup/glTF-Sample-Models; rendered (skinned, shaded, patterned) by vksplat avatar make-dataset.'
cargo run --release --quiet --bin vksplat -- avatar make-dataset "$rig" -o "$out" --attribution "$credit" "$@"
