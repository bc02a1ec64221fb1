#!/usr/bin/env bash
# The built-in quadruped on bumpy ground, for `gruppo train --task quadruped --model OUT`.
# Converts models/quadruped/quadruped.urdf as the built-in model is (position servos, kp 40),
# replaces its floor plane with a 16 m x 16 m height field of 64 x 64 samples whose bumps
# rise HEIGHT metres (default 0.08) over about 0.6 m, and lifts the trunk onto it.
# Usage: benches/terrain.sh OUT.xml [HEIGHT]
# Env: BIN (default target/release/gruppo).
set -euo pipefail
out=$1 height=${2:-0.08}
BIN=${BIN:-target/release/gruppo}
here=$(cd "$(dirname "$0")/.." && pwd)
log=$("$BIN" convert "$here/models/quadruped/quadruped.urdf" -o "$out" --actuator position \
  --kp 40 --force 2>&1) || { echo "$log" >&2; exit 1; }
python3 - "$out" "$height" <<'EOF'
import math, sys
path, height = sys.argv[1], float(sys.argv[2])
n = 64
# MuJoCo scales the samples to [0, 1] and then by the field's height.
samples = " ".join(
    "%.4f" % (0.5 + 0.5 * math.sin(1.3 * r) * math.cos(1.1 * c)) for r in range(n) for c in range(n)
)
xml = open(path).read()
floor = '<geom name="floor" type="plane" size="0 0 0.05" rgba="0.8 0.9 0.8 1"/>'
trunk = '<body name="trunk" pos="0 0 0.4350">'
for part in (floor, trunk):
    if part not in xml:
        sys.exit(f"{path}: the converted quadruped has no `{part}`; update benches/terrain.sh")
xml = xml.replace(
    "<asset>",
    f'<asset>\n    <hfield name="bumps" nrow="{n}" ncol="{n}" size="8 8 {height} 0.1" '
    f'elevation="{samples}"/>',
    1,
)
xml = xml.replace(floor, '<geom name="floor" type="hfield" hfield="bumps" rgba="0.8 0.9 0.8 1"/>')
# The field's top is at most `height` above z = 0; the base starts its own height above that.
xml = xml.replace(trunk, f'<body name="trunk" pos="0 0 {0.435 + height + 0.02:.4f}">')
open(path, "w").write(xml)
EOF
echo "wrote $out"
