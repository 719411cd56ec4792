#!/usr/bin/env bash
# The --processes lockstep determinism tests on a busy machine: BUSY CPU-bound loops beside
# REPS runs of each (the classic and the CAN FD twin), pass/fail counted.
#
#   .ci/vcan-vm -- bash benchmarks/lockstep_under_load.sh [REPS] [BUSY]   (defaults 3 and 2)
#
# Needs a vcan0 (that is what .ci/vcan-vm gives). Run from the checkout to test.
set -u
reps=${1:-3}
busy=${2:-2}
pids=()
for _ in $(seq "$busy"); do (while :; do :; done) & pids+=($!); done
trap 'kill "${pids[@]}" 2>/dev/null' EXIT
python -c "import hil, subprocess; print('tree:', hil.__file__, subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], capture_output=True, text=True).stdout.strip())"
pass=0 fail=0
for r in $(seq "$reps"); do
    for t in tests/test_socketcan_closed_loop.py tests/test_socketcan_fd.py; do
        if python -m pytest -q -p no:cacheprovider -m socketcan "$t" -k processes_lockstep >/tmp/lockstep-under-load.$$ 2>&1; then
            pass=$((pass + 1)); echo "run $r $t: passed"
        else
            fail=$((fail + 1)); echo "run $r $t: FAILED"; grep -E "^E " /tmp/lockstep-under-load.$$ | head -5
        fi
    done
done
rm -f /tmp/lockstep-under-load.$$
echo "lockstep under load ($busy busy loops): $pass passed, $fail failed"
[ "$fail" -eq 0 ]
