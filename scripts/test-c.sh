#!/usr/bin/env bash
# Checks `cppo export` with independent compilers and runtimes (scripts/test.sh calls it):
#
#  1. the C policy, compiled by the host's cc (-std=c99 -Wall -Wextra -Werror -pedantic), on
#     1000 observations of real rollouts against the Rust policy, and its self test;
#  2. the ONNX model run by onnxruntime (PyPI, in a venv of its own) and the JSON model file
#     run by the README's numpy-only snippet, on the same observations;
#  3. the Crazyflie app's pure-C parts (observation adapter, RPM -> PWM, arming harness),
#     host-compiled and unit-tested against the simulator's own observations;
#  4. the Cortex-M4 build (arm-none-eabi-gcc -mcpu=cortex-m4 -mthumb -mfloat-abi=hard
#     -mfpu=fpv4-sp-d16 -O2): a bare-metal image linked with -nostdlib, its flash and RAM
#     (arm-none-eabi-size), stack use, operation count and an estimated time per inference.
#
# Usage: scripts/test-c.sh [CHECKPOINT]   (default: a tiny checkpoint trained here, in seconds)
# Installs what it needs: Debian's gcc-arm-none-eabi and libnewlib-arm-none-eabi (as root),
# and onnxruntime + numpy from PyPI into target/test-c/venv. Fails loudly.
set -euo pipefail
cd "$(dirname "$0")/.."
W=target/test-c
mkdir -p "$W"

apt_install() {
    if [ "$(id -u)" != 0 ]; then
        echo "error: $* missing and not root: install them (apt-get install -y $*)" >&2
        exit 1
    fi
    apt-get install -y -q "$@" >/dev/null 2>&1 || { apt-get update -q >/dev/null && apt-get install -y -q "$@" >/dev/null; }
}
command -v cc >/dev/null || apt_install gcc libc6-dev
if ! command -v arm-none-eabi-gcc >/dev/null || [ ! -d /usr/lib/arm-none-eabi/newlib ]; then
    apt_install gcc-arm-none-eabi libnewlib-arm-none-eabi
fi
command -v python3 >/dev/null || apt_install python3 python3-venv
python3 -c "import ensurepip" 2>/dev/null || apt_install python3-venv
PY="$W/venv/bin/python"
if ! "$PY" -c "import onnxruntime, numpy" 2>/dev/null; then
    rm -rf "$W/venv"
    python3 -m venv "$W/venv"
    "$W/venv/bin/pip" install -q --disable-pip-version-check onnxruntime numpy
fi

cargo build --locked -q -p cppo-cli
CPPO=target/debug/cppo
CKPT="${1:-}"
if [ -z "$CKPT" ]; then
    cat > "$W/tiny.toml" <<'EOF'
seed = 5

[train]
epochs = 3
steps_per_epoch = 512
num_envs = 4
wall_clock = false

[algo]
minibatch_size = 128

[env]
scenario = "crossing"

# The adapter's optional groups: the action history, the disturbance observer and the
# action delay.
[env.obs]
last_actions = 2
disturbance = true
action_delay = true
EOF
    rm -rf "$W/run"
    "$CPPO" train --config "$W/tiny.toml" --out "$W/run" --quiet >/dev/null
    CKPT="$W/run/checkpoint.json"
fi
OUT="$W/export"
rm -rf "$OUT"
"$CPPO" export --checkpoint "$CKPT" --format c,onnx,json --test-vectors 1000 --out "$OUT" >/dev/null
echo "exported $CKPT to $OUT"

CFLAGS="-std=c99 -Wall -Wextra -Werror -pedantic"

# 1. Host C compiler vs the Rust policy.
cc $CFLAGS -O2 -I "$OUT" -o "$W/check_policy" crates/cli/tests/c/check_policy.c "$OUT/cppo_policy.c"
line=$("$W/check_policy" "$OUT/test_vectors.csv")
echo "C ($(cc --version | head -n1)): $line"
echo "$line" | awk '{ for (i = 1; i <= NF; i++) { split($i, kv, "="); v[kv[1]] = kv[2] } }
    END { ok = v["n"] == 1000 && v["self_test"] == 0 && v["action_max_abs"] + 0 <= 1e-5 && v["rpm_max_rel"] + 0 <= 1e-6;
          if (!ok) { print "error: the C policy does not match the Rust policy" > "/dev/stderr"; exit 1 } }'

# 2. onnxruntime and numpy vs the Rust policy.
"$PY" scripts/check_export.py "$OUT"

# 3. The Crazyflie app's pure-C parts on the host.
D=deploy/crazyflie
cc $CFLAGS -O2 -I "$OUT" -I "$D/src" -o "$W/test_host" "$D/test/test_host.c" \
    "$D/src/cppo_adapter.c" "$D/src/cppo_motors.c" "$D/src/cppo_harness.c" "$OUT/cppo_policy.c" -lm
"$W/test_host" "$OUT/test_vectors.csv"

# 4. Cortex-M4F build.
M4="-mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16 -O2"
arm-none-eabi-gcc $CFLAGS $M4 -fstack-usage -c "$OUT/cppo_policy.c" -o "$W/cppo_policy_m4.o"
arm-none-eabi-gcc -std=c99 -Wall -Wextra -Werror $M4 -ffreestanding -I "$OUT" -c "$D/test/m4_image.c" -o "$W/m4_image.o"
arm-none-eabi-gcc $M4 -nostdlib -T "$D/test/m4.ld" -o "$W/cppo_m4.elf" "$W/m4_image.o" "$W/cppo_policy_m4.o"
for f in cppo_adapter cppo_motors cppo_harness; do
    arm-none-eabi-gcc $CFLAGS $M4 -I "$OUT" -I "$D/src" -c "$D/src/$f.c" -o "$W/${f}_m4.o"
done
echo "Cortex-M4 ($(arm-none-eabi-gcc --version | head -n1)):"
arm-none-eabi-size "$W/cppo_policy_m4.o" "$W/cppo_adapter_m4.o" "$W/cppo_motors_m4.o" "$W/cppo_harness_m4.o"
echo "bare-metal image with the policy only, linked with -nostdlib (no libc, no libm):"
arm-none-eabi-size "$W/cppo_m4.elf"
# Stack: cppo_policy_mean_action's frame plus the larger of its callees' (upper bound: both).
stack=$(awk -F'\t' '$1 ~ /:(cppo_policy_mean_action|cppo_dense|cppo_policy_normalize)$/ { s += $2 } END { print s }' "$W/cppo_policy_m4.su")
h="$OUT/cppo_policy.h"
def() { awk -v k="$1" '$1 == "#define" && $2 == k { print $3 }' "$h"; }
macs=$(def CPPO_MACS); muladd=$(def CPPO_OPS_MUL_ADD); div=$(def CPPO_OPS_DIV); cmp=$(def CPPO_OPS_CMP)
# Cycle model (Cortex-M4 TRM instruction timings; the -O2 inner loop is 2 VLDM + VMUL + VADD
# + CMP + BNE): 9 cycles per multiply-accumulate without flash stalls, 14 with the worst wait
# states on the weight loads; 14 per VDIV; 1 to 3 per other float operation. An estimate, not
# a measurement: no hardware was used.
awk -v macs="$macs" -v muladd="$muladd" -v div="$div" -v cmp="$cmp" -v stack="$stack" 'BEGIN {
    other = muladd - 2 * macs + cmp;
    lo = 9 * macs + 14 * div + other; hi = 14 * macs + 14 * div + 3 * other;
    printf "per inference: %d MACs, %d float multiplies/adds, %d divisions, %d comparisons; stack <= %d bytes, no static RAM\n", macs, muladd, div, cmp, stack;
    printf "estimated %.0f-%.0f cycles = %.2f-%.2f ms at 168 MHz\n", lo, hi, lo / 168e3, hi / 168e3 }'
echo "C and ONNX checks passed"
