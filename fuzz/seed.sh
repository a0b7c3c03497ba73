#!/bin/bash
# Seeds the fuzz corpora (fuzz/corpus/<target>/) from heapflow's own files: the shipped
# scene, launch and campaign YAML; a profile CSV; a small sim's pile, checkpoint and bag
# (tests/common/small_pile.yaml), and that bag's messages as CDR seeds. Pile and
# checkpoint seeds lose their 8-byte checksum (the targets add it back). Needs a built
# heapflow (HEAPFLOW, default target/release/heapflow) and Python with `mcap`
# (HEAPFLOW_PEER_PYTHON, e.g. the tests' peer venv). Nothing here speaks DDS.
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
HF=${HEAPFLOW:-$ROOT/target/release/heapflow}
PY=${HEAPFLOW_PEER_PYTHON:-python3}
C=$ROOT/fuzz/corpus
W=$(mktemp -d)
trap 'rm -rf "$W"' EXIT
mkdir -p "$C"/{yaml,profile_csv,cdr,pile,checkpoint,mcap}

cp "$ROOT"/launch_configs/*.yaml "$ROOT"/tests/common/small_pile.yaml "$C/yaml/"
for f in "$ROOT"/launch_configs/campaigns/*.yaml; do cp "$f" "$C/yaml/campaign_${f##*/}"; done

# 40 pixels, 6 scans, some without a return.
"$PY" - "$C/profile_csv/scans.csv" <<'PY'
import sys
rows = ["time_s" + "".join(f", {i * 0.05:.3f}" for i in range(40))]
for t in range(6):
    rows.append(f"{t * 0.02:.2f}" + "".join(", nan" if i % 7 == 3 else f", {5 - 0.1 * i:.3f}" for i in range(40)))
open(sys.argv[1], "w").write("\n".join(rows) + "\n")
PY

S=$ROOT/tests/common/small_pile.yaml
"$HF" pile "$S" --quiet --out "$W/small.hfpile"
"$HF" sim "$S" --quiet --duration 0.3 --pile "$W/small.hfpile" --out "$W/bag"
"$HF" sim "$S" --quiet --duration 0.3 --pile "$W/small.hfpile" --checkpoint-every 0.1 \
    --stop-after-checkpoint 1 --out "$W/ck"
head -c -8 "$W/small.hfpile" > "$C/pile/small"
head -c -8 "$W/ck/heapflow-checkpoint.bin" > "$C/checkpoint/small"
cp "$W/bag/bag_0.mcap" "$C/mcap/small.mcap"

# One message of each type the bag holds, prefixed by the cdr target's type byte.
"$PY" - "$W/bag/bag_0.mcap" "$C/cdr" <<'PY'
import sys
from mcap.reader import make_reader
order = ["heapflow_msgs/msg/ProfileScan", "heapflow_msgs/msg/VibrationState",
         "rosgraph_msgs/msg/Clock", "heapflow_msgs/msg/FlowEstimate",
         "heapflow_msgs/msg/NdtFit", "heapflow_msgs/msg/VelocityProfile",
         "heapflow_msgs/msg/ShearBand", "sensor_msgs/msg/PointCloud2"]
seen = set()
for schema, channel, message in make_reader(open(sys.argv[1], "rb")).iter_messages():
    if schema.name in order and schema.name not in seen:
        seen.add(schema.name)
        k = order.index(schema.name)
        open(f"{sys.argv[2]}/{schema.name.rsplit('/', 1)[1]}", "wb").write(bytes([k]) + message.data)
print("cdr seeds:", ", ".join(sorted(seen)), file=sys.stderr)
PY
echo "corpora in $C" >&2
