#!/usr/bin/env bash
# The whole test suite: every test binary at lavapipe subgroup sizes 8 (default), 4 and 16
# (LP_NATIVE_VECTOR_WIDTH=256/128/512), with the validation layer on (tests force it).
# Mesa 22.3's shader cache ignores the vector width in its key, so it is disabled here.
# On a real GPU the width variable is ignored and the three runs are the same run.
set -euo pipefail
cd "$(dirname "$0")/.."
export VKSPLAT_VALIDATION=1 MESA_SHADER_CACHE_DISABLE=true
cargo build --tests --quiet
for width in 256 128 512; do
  echo "=== LP_NATIVE_VECTOR_WIDTH=$width"
  LP_NATIVE_VECTOR_WIDTH=$width cargo test --quiet "$@"
done
