"""Save a URDF's chain as Pinocchio's text model for benches/pinocchio/bench.cpp.

Usage: python3 benches/pinocchio/model.py URDF OUT.txt [JOINT=POSITION ...]
The joints named are locked at the given positions (buildReducedModel), as cangate's
`[model] locked_positions` does, so both sides time the same chain.
"""

import sys

import pinocchio as pin


def main(argv):
    if len(argv) < 3:
        sys.exit(__doc__)
    full = pin.buildModelFromUrdf(argv[1])
    q = pin.neutral(full)
    lock = []
    for arg in argv[3:]:
        name, value = arg.split("=", 1)
        jid = full.getJointId(name)
        if jid >= full.njoints:
            sys.exit(f"no joint {name} in {argv[1]}")
        q[full.joints[jid].idx_q] = float(value)
        lock.append(jid)
    model = pin.buildReducedModel(full, lock, q) if lock else full
    model.saveToText(argv[2])


if __name__ == "__main__":
    main(sys.argv)
