#!/bin/sh
# The estimator matrix of docs/experiments.md: ten seeded trials of each
# cell (scenarios, recorded trajectories, rates, pixel noise, a start in
# motion), one line per cell: ATE median (mm), NEES mean position /
# rotation. Usage: tests/scripts/estimator_matrix.sh [ISFM_BINARY] [extra
# montecarlo flags, e.g. --config FILE]. Trajectories come from $ISFM_DATA
# (default ../shared/data beside the repository).
set -eu
bin="${1:-target/release/isfm}"
[ $# -gt 0 ] && shift
data="${ISFM_DATA:-$(dirname "$0")/../../../shared/data}"
t="$data/trajectories"
udel="--trajectory $t/udel_gore.txt"
cell() {
    # A cell whose runs all fail points at its errors rather than print zeros.
    name="$1"
    shift
    # shellcheck disable=SC2086
    "$bin" montecarlo --trials 10 --jobs 2 "$@" ${EXTRA:-} 2>"${TMPDIR:-/tmp}/matrix-$name.err" |
        awk -v n="$name" -v err="${TMPDIR:-/tmp}/matrix-$name.err" '
            $1 == "ate_rmse_m" { ate = $4 * 1000 }
            $1 == "nees_pos" { p = $3 }
            $1 == "nees_rot" { r = $3 }
            END { if (p == "") { printf "%-14s failed: see %s\n", n, err; exit }
                  # still: no motion, so no alignment and no ATE.
                  if (ate == "") printf "%-14s      -- mm  %6.2f / %6.2f\n", n, p, r
                  else printf "%-14s %7.1f mm  %6.2f / %6.2f\n", n, ate, p, r }'
}
EXTRA="$*"
cell generic
cell generic-1px --pixel-sigma 1
cell generic-800 --imu-rate 800
cell circle --scenario circle
cell still --scenario still
cell udel $udel
cell udel-400 $udel --imu-rate 400
cell udel-800 $udel --imu-rate 800
cell udel-100 $udel --imu-rate 100
cell udel-motion $udel --start 20
cell openvins-like $udel --start 20 --camera-rate 10 --imu-rate 400 --pixel-sigma 1 --max-features 250
cell v103 --trajectory "$t/euroc_v1_03_difficult.txt"
cell uzh --trajectory "$t/uzhfpv_indoor_forward_3.txt" --duration 45
cell tum --trajectory "$t/tum_corridor1_512_16_okvis.txt"
