#!/usr/bin/env bash
# The whole test suite, validation layer on (tests force it): every test binary at lavapipe
# subgroup size 8 (LP_NATIVE_VECTOR_WIDTH=256), then the binaries whose kernels depend on the
# subgroup size (subgroup reductions, scans, sorts, blend shapes) again at sizes 4 and 16
# (widths 128 and 512). Arguments are passed to every `cargo test` (e.g. a test-name filter).
# The runs are not --quiet: the log names every binary and its time (`finished in`).
#
# Shader cache: lavapipe spends most of a short test compiling shaders (a 2-iteration training
# run: ~11 s of LLVM compilation, ~1 s of work), so Mesa's on-disk cache is on, but with one
# cache directory per vector width: Mesa 22.3 leaves the width out of its cache key and would
# hand code compiled for one width to another. VKSPLAT_TEST_NO_SHADER_CACHE=1 turns it off.
# On a real GPU the width variable is ignored and the extra runs repeat the first.
set -euo pipefail
cd "$(dirname "$0")/.."
export VKSPLAT_VALIDATION=1
cache_root="${VKSPLAT_TEST_SHADER_CACHE:-$PWD/target/mesa-shader-cache}"

# The binaries run at every width: what a subgroup size can change. (tests/embed.rs records the
# same kernels into caller buffers; tests/render.rs checks that path at every width.)
subgroup_sensitive=(sort scan profile render render2dgs golden backward backward2dgs loss surface_loss feature_loss features identity_loss loop_limit densify errors contributors single_submission)

run_width() {
  local width=$1
  shift
  echo "=== LP_NATIVE_VECTOR_WIDTH=$width"
  if [ "${VKSPLAT_TEST_NO_SHADER_CACHE:-0}" = 1 ]; then
    MESA_SHADER_CACHE_DISABLE=true LP_NATIVE_VECTOR_WIDTH=$width cargo test "$@"
  else
    # Mesa creates only the last path component of the cache directory.
    mkdir -p "$cache_root/width-$width"
    MESA_SHADER_CACHE_DISABLE=false MESA_SHADER_CACHE_DIR="$cache_root/width-$width" \
      LP_NATIVE_VECTOR_WIDTH=$width cargo test "$@"
  fi
}

# `cargo test --no-run` builds exactly what the runs below execute (the test profile, opt-level 2);
# `cargo build --tests` would build the dev profile and leave cargo test to build everything again.
cargo test --no-run --quiet
start=$(date +%s)
run_width 256 "$@"
tests=()
for t in "${subgroup_sensitive[@]}"; do tests+=(--test "$t"); done
# Left out at the other widths: the feature gradients' finite-difference checks (both blend
# shapes; `--skip` matches both names) and the feature backward's run-to-run bit identity
# (tests/backward.rs checks the deterministic reduction at every width). The feature backward's subgroup-dependent code is the
# per-splat reduction it shares with the colour backward (glsl/backward/blend_backward_body.glsl),
# which tests/backward.rs and tests/backward2dgs.rs check against finite differences at every
# width; the feature chunking, the other thing a subgroup size changes, is checked at every
# width by tests/features.rs's reference and chunked-vs-unchunked tests.
for width in 128 512; do
  run_width "$width" "${tests[@]}" "$@" -- --skip feature_gradients_match_finite_differences \
    --skip deterministic_feature_backward_is_bit_identical
done
# The wide variants (buffers through device addresses, src/vk/wide.rs; lavapipe has them) against
# the CPU references: these binaries' shared context with wide_always=on, at the default width.
# tests/wide.rs compares the frame's and the backward's wide variants with their narrow forms bit
# for bit and runs buffers over the storage range; this checks the forward, the sorts,
# densification, MCMC and the identity kNN term against the references directly (~50 s).
wide_tests=(render render2dgs sort densify mcmc identity_consistency)
tests=()
for t in "${wide_tests[@]}"; do tests+=(--test "$t"); done
echo "=== VKSPLAT_TEST_TUNE=wide_always=on"
VKSPLAT_TEST_TUNE=wide_always=on run_width 256 "${tests[@]}" "$@"
echo "=== test suite passed in $(( $(date +%s) - start )) s"
