#!/usr/bin/env bash
# Regenerates tests/golden/*.exr: renders every golden view on the GPU and with the f64
# reference renderer, and writes a golden only if the two agree (max |ΔRGB| <= 1e-4); any
# disagreement is refused and the script fails. Validation is on, as in every test.
set -euo pipefail
cd "$(dirname "$0")/.."
export VKSPLAT_VALIDATION=1 VKSPLAT_REGEN_GOLDEN=1
cargo test --quiet --test golden -- --ignored regenerate_goldens --nocapture
git status --short tests/golden
