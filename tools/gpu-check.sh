#!/usr/bin/env bash
# The test suite's data-free binaries and the data-free benchmarks on a real GPU, in one go, for
# a machine that has a Vulkan driver but no Rust toolchain (and no network): the binaries are
# built here and carried there.
#
#   bash tools/gpu-check.sh prepare   # here: build, strip and stage into .gpu/ (ignored by git):
#                                     # test and bench binaries, vksplat, the Vulkan loader and
#                                     # the Khronos validation layer as .debs (apt download)
#   bash tools/gpu-check.sh run       # there, from the repo root, with .gpu carried: unpack the
#                                     # .debs, pick the NVIDIA ICD if the loader finds none, then
#                                     # vksplat info, every staged test binary (validation on, as
#                                     # here) and every staged bench (quick); into $OUT (or
#                                     # .gpu/out): verdicts.txt (a line per binary), info.txt,
#                                     # logs.tar.gz (every log and the benches' JSON reports)
#
# Staged: the test binaries that read no files from ../shared/data or tests/golden (their paths
# are compiled in as this checkout's, which the GPU machine does not have) and the benches that
# generate their scenes. With the device tool: run `prepare` here, then one `run` call with
# carry [".gpu"] and command `bash tools/gpu-check.sh run` (timeout 600 s; the suite's
# subgroup-sensitive checks then run at the GPU's subgroup size, 32 on NVIDIA, 64 on AMD).
# Nothing here assumes lavapipe; `run` also works on this machine (lavapipe) as a dry run
# (GPU_CHECK_ONLY=REGEX runs only the binaries whose staged name matches, e.g. 'sort|scan').
set -uo pipefail
cd "$(dirname "$0")/.."
stage=.gpu

tests=(adam backward backward2dgs bindings densify depth_loss embed errors feature_loss features hf_loss
  identity_consistency identity_loss loop_limit loss profile reference2dgs reference_features scan
  single_submission sort surface_loss wide)
benches=(sort train loss densify surface_loss hf_loss features contributors scale)

# "name path" of the executables of the targets of kind $1 that `cargo ${@:2} --no-run` builds.
executables() {
  local kind=$1
  shift
  cargo "$@" --no-run --message-format=json 2>/dev/null |
    KIND=$kind python3 -c 'import json, os, sys
for line in sys.stdin:
    try:
        m = json.loads(line)
    except ValueError:
        continue
    if m.get("reason") == "compiler-artifact" and m.get("executable") and os.environ["KIND"] in m["target"]["kind"]:
        print(m["target"]["name"], m["executable"])'
}

prepare() {
  set -e
  grep -qx "/$stage/" .git/info/exclude 2>/dev/null || echo "/$stage/" >>.git/info/exclude
  rm -rf "$stage" && mkdir -p "$stage/debs"
  local bin
  bin=$(mktemp -d)
  local args=()
  for t in "${tests[@]}"; do args+=(--test "$t"); done
  executables test test --release "${args[@]}" | while read -r name exe; do cp "$exe" "$bin/test-$name"; done
  args=()
  for b in "${benches[@]}"; do args+=(--bench "$b"); done
  executables bench bench "${args[@]}" | while read -r name exe; do cp "$exe" "$bin/bench-$name"; done
  cargo build --release --quiet --bin vksplat
  cp target/release/vksplat "$bin/vksplat"
  strip "$bin"/*
  # Stripped they are ~3-4 MB each, over the device tool's 64 MiB together; xz takes them to ~9.
  tar cJf "$stage/bin.tar.xz" -C "$bin" .
  local staged
  staged=$(ls "$bin" | wc -l)
  rm -rf "$bin"
  # The loader and the validation layer, as the device tool's recipe fetches them.
  local o=(-oAPT::Architecture=amd64 -oAPT::Architectures=amd64 -oDir::State::Lists=/tmp/amd64)
  mkdir -p /tmp/amd64/partial
  apt-get "${o[@]}" update -qq
  (cd "$stage/debs" && apt-get "${o[@]}" download -qq libvulkan1 vulkan-validationlayers)
  cp tools/gpu-check.sh "$stage/"
  echo "staged $staged binaries and $(ls "$stage/debs" | wc -l) packages:" \
    "$(du -sm "$stage" | cut -f1) MiB (the device tool carries at most 64 MiB with the working tree)"
  set +e
}

run() {
  # The device tool brings back at most 8 files: the verdicts, vksplat info and one archive.
  local out=${OUT:-$stage/out}
  local logs
  logs=$(mktemp -d)
  mkdir -p "$out"
  local bin=/tmp/vksplat-gpu-bin
  rm -rf "$bin" && mkdir -p "$bin" && tar xJf "$stage/bin.tar.xz" -C "$bin" || return 1
  if ! ldconfig -p 2>/dev/null | grep -q libvulkan.so.1 || ! ls /usr/share/vulkan/explicit_layer.d 2>/dev/null | grep -q khronos; then
    for f in "$stage"/debs/*.deb; do dpkg -x "$f" /; done
    ldconfig
  fi
  local icd=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
  if [ -z "${VK_DRIVER_FILES:-}" ] && [ -f "$icd" ]; then export VK_DRIVER_FILES=$icd; fi
  export VKSPLAT_VALIDATION=1 VKSPLAT_BENCH_QUICK=1 VKSPLAT_BENCH_REPORT_DIR=$logs
  local verdicts="$out/verdicts.txt"
  : >"$verdicts"
  "$bin/vksplat" info 2>&1 | tee "$out/info.txt"
  local only=${GPU_CHECK_ONLY:-.}
  for exe in "$bin"/test-*; do
    local name=${exe##*/}
    [[ $name =~ $only ]] || continue
    local start=$SECONDS
    if "$exe" --test-threads=4 >"$logs/$name.log" 2>&1; then status=ok; else status=FAILED; fi
    echo "$name $status $((SECONDS - start)) s $(grep -E '^test result' "$logs/$name.log" | tail -1)" | tee -a "$verdicts"
  done
  for exe in "$bin"/bench-*; do
    local name=${exe##*/}
    [[ $name =~ $only ]] || continue
    local start=$SECONDS
    if "$exe" --bench >"$logs/$name.log" 2>&1; then status=ok; else status=FAILED; fi
    echo "$name $status $((SECONDS - start)) s" | tee -a "$verdicts"
  done
  tar czf "$out/logs.tar.gz" -C "$logs" .
  rm -rf "$logs"
  ! grep -q FAILED "$verdicts"
}

case "${1:-}" in
  prepare) prepare ;;
  run) run ;;
  *)
    echo "usage: tools/gpu-check.sh prepare|run" >&2
    exit 2
    ;;
esac
