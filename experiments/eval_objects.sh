#!/usr/bin/env bash
# ObjectNet's Car AP (KITTI protocol) on test drives, and the mean over them.
#   bash experiments/eval_objects.sh CHECKPOINT OUT [BAG ...]     (default: bags/table2/drive_101 drive_102)
# Inference with score threshold 0.05 so that the whole precision-recall curve is scored; per drive:
# OUT/objects_<drive>.txt (tables and the error breakdown) and .json; predictions are reused when present.
set -euo pipefail
if [ $# -lt 2 ]; then echo "usage: $0 CHECKPOINT OUT [BAG ...]" >&2; exit 2; fi
ckpt=$1; out=$2; shift 2
bags=("$@"); [ ${#bags[@]} -gt 0 ] || bags=(bags/table2/drive_101 bags/table2/drive_102)
py=${PYTHON:-.venv/bin/python}
mkdir -p "$out"
printf "objdepth:\n  ros__parameters:\n    perception:\n      score_threshold: 0.05\n" > "$out/params.yaml"
for bag in "${bags[@]}"; do
  d=$(basename "$bag")
  [ -e "$out/pred_$d" ] || OMP_NUM_THREADS=1 $py -m objdepth_ros.cli infer --checkpoint "$ckpt" --bag "$bag" \
      --out "$out/pred_$d" --params "$out/params.yaml" --no-colormap > "$out/infer_$d.log" 2>&1 \
      || { echo "inference failed; see $out/infer_$d.log" >&2; exit 1; }
  OMP_NUM_THREADS=1 $py -m objdepth_ros.cli eval objects --pred "$out/pred_$d" --gt "$bag" \
      --json "$out/objects_$d.json" --classes Car > "$out/objects_$d.txt" 2> "$out/eval_$d.log" \
      || { echo "evaluation failed; see $out/eval_$d.log" >&2; exit 1; }
done
$py - "$out" "${bags[@]}" <<'PY'
import json
import sys
from pathlib import Path

out, bags = Path(sys.argv[1]), sys.argv[2:]
rows = []
for bag in bags:
    r = json.loads((out / f"objects_{Path(bag).name}.json").read_text())
    car, loose = r["classes"]["Car"], r["loose"]["classes"]["Car"]
    row = {m: car[m]["AP40"]["moderate"] for m in ("bbox", "bev", "3d", "aos")}
    row.update({f"{m}@0.5": loose[m]["AP40"]["moderate"] for m in ("bev", "3d")})
    row.update({f"R11 {m}": car[m]["AP11"]["moderate"] for m in ("bbox", "bev", "3d")})
    rows.append(row)
    print(Path(bag).name, {k: round(v, 2) for k, v in row.items()})
print("mean (Car, AP|R40 moderate)", {k: round(sum(r[k] for r in rows) / len(rows), 2) for k in rows[0]})
PY
