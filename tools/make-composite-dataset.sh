#!/usr/bin/env bash
# Composes the multi-object test dataset (issue 11; src/dataset/composite.rs): the donut and
# fruit-drops splats and a crop of gsplat's garden points from ../shared/data, placed at known
# spots and filmed by the f64 reference renderer (images, exact and label-noised object ids,
# depth priors, ground-truth depth and scene). Not committed: the sources are research-only.
# Usage: tools/make-composite-dataset.sh OUT [--size 128] [--views 32] [--per-object N] ...
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:?usage: tools/make-composite-dataset.sh OUT [options]}
shift
cargo run --release --quiet --example make_composite -- -o "$out" --data "${VKSPLAT_DATA:-../shared/data}" "$@"
