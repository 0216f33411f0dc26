#!/usr/bin/env bash
# Pinocchio's C++ and cangate on the same chains, the same 256 states and the same method
# (median of 7 rounds of 200 000 calls): rnea, crba and the tool-frame Jacobian, for arm6, the
# UR5 and the Panda (fingers locked at 0.03 m). Prints one table: Pinocchio ns, cangate ns, ratio.
#
# Usage: bash benches/model_vs_pinocchio.sh
# Needs: `python3 -m pip install pin` (Pinocchio's wheel: its headers and libraries under
# cmeel.prefix), Eigen's headers (Debian's libeigen3-dev, or the wheel's if it ships them) and g++.
# Pinocchio's side: benches/pinocchio/bench.cpp on models saved by benches/pinocchio/model.py;
# cangate's side: the `vs_pin_*` benches of benches/model.rs.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! python3 -m pip show pin >/dev/null 2>&1 || ! python3 -c "import pinocchio" 2>/dev/null; then
    echo "Pinocchio is not installed: python3 -m pip install pin" >&2
    exit 1
fi
PIN_VERSION=$(python3 -c "import pinocchio; print(pinocchio.__version__)")
PREFIX=$(python3 -c "import cmeel, os; print(os.path.join(os.path.dirname(os.path.dirname(cmeel.__file__)), 'cmeel.prefix'))")
if [ ! -d "$PREFIX/include/pinocchio" ] || [ ! -d "$PREFIX/lib" ]; then
    echo "no Pinocchio headers or libraries under $PREFIX" >&2
    exit 1
fi
if pkg-config --exists eigen3 2>/dev/null; then
    EIGEN=$(pkg-config --cflags eigen3)
elif [ -d "$PREFIX/include/eigen3" ]; then
    EIGEN="-I$PREFIX/include/eigen3"
else
    echo "no Eigen headers: apt-get install libeigen3-dev" >&2
    exit 1
fi

OUT="${CARGO_TARGET_DIR:-target}/pinocchio"
mkdir -p "$OUT"
BIN="$OUT/bench"
if [ ! -x "$BIN" ] || [ benches/pinocchio/bench.cpp -nt "$BIN" ]; then
    echo "building $BIN (Pinocchio $PIN_VERSION; a few minutes)" >&2
    # The Boost limits are the ones Pinocchio's own build uses for its joint variant.
    g++ -O3 -march=native -DNDEBUG -std=c++17 \
        -DBOOST_MPL_CFG_NO_PREPROCESSED_HEADERS -DBOOST_MPL_LIMIT_LIST_SIZE=30 \
        -DBOOST_MPL_LIMIT_VECTOR_SIZE=30 -DBOOST_FUSION_INVOKE_MAX_ARITY=12 \
        benches/pinocchio/bench.cpp $EIGEN -I"$PREFIX/include" -L"$PREFIX/lib" \
        -lpinocchio_default -lboost_serialization -Wl,-rpath,"$PREFIX/lib" -o "$BIN"
fi

U=tests/fixtures/urdf
# name, URDF, tool frame, locked joints (as benches/model.rs loads them).
MODELS=(
    "arm6 $U/arm6.urdf tool0"
    "ur5 $U/vendor/ur5_robot.urdf tool0"
    "panda $U/vendor/panda.urdf panda_hand_tcp panda_finger_joint1=0.03 panda_finger_joint2=0.03"
)
: >"$OUT/pinocchio.txt"
for m in "${MODELS[@]}"; do
    set -- $m
    name=$1 urdf=$2 tool=$3
    shift 3
    python3 benches/pinocchio/model.py "$urdf" "$OUT/$name.txt" "$@"
    echo "running Pinocchio on $name" >&2
    "$BIN" "$OUT/$name.txt" "$tool" 2>/dev/null | sed "s/^/$name /" >>"$OUT/pinocchio.txt"
done

echo "running cangate (cargo bench --bench model -- vs_pin)" >&2
cargo bench --bench model -- vs_pin --sample-count 7 --sample-size 200000 >"$OUT/cangate.txt"

python3 - "$OUT/pinocchio.txt" "$OUT/cangate.txt" "$PIN_VERSION" <<'PY'
import re
import sys

pin = {}
for line in open(sys.argv[1]):
    name, key, value = line.split()
    pin[(name, key)] = float(value)
unit = {"ns": 1.0, "µs": 1e3, "ms": 1e6, "s": 1e9}
ours = {}
for line in open(sys.argv[2]):
    m = re.search(r"vs_pin_(\w+?)_(rnea|crba|jacobian)\s", line)
    if m:
        median = line.split("│")[2].split()
        ours[(m.group(1), m.group(2))] = float(median[0]) * unit[median[1]]
print(f"Pinocchio {sys.argv[3]} (C++) and cangate, median ns per call, 7 rounds of 200 000 calls")
print(f"{'model':<6} {'dof':>3} {'algorithm':<9} {'pinocchio':>10} {'cangate':>10} {'ratio':>6}")
for name in ("arm6", "ur5", "panda"):
    dof = int(pin[(name, "dof")])
    for alg in ("rnea", "crba", "jacobian"):
        p, c = pin[(name, alg)], ours[(name, alg)]
        print(f"{name:<6} {dof:>3} {alg:<9} {p:>10.1f} {c:>10.1f} {c / p:>6.2f}")
print("ratio: cangate / Pinocchio (below 1: cangate faster)")
PY
