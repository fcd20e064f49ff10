#!/usr/bin/env bash
# The demo's depth recipe at other step counts, on an existing demo folder's drives and ObjectNet, one
# thread per training: the baseline for BASE steps, then the full model as the baseline fine-tuned with
# objects for FT steps (the commands `objdepth demo` runs, with the same config and seeds), both inferred
# and scored on the demo's test drives with `objdepth eval depth`.
#   bash experiments/demo_recipe.sh DEMO_DIR OUT BASE FT [TRAIN_BAG ...]
# DEMO_DIR is a finished `objdepth demo --out DEMO_DIR` (its data/ and objnet/); the training drives default
# to its data/train_*, the ObjectNet to its objnet/ (OBJNET=CHECKPOINT for another), the config to
# config/train_synth_cpu.yaml (CONFIG=YAML for another). Writes OUT/{baseline,full}/ runs, OUT/pred/, OUT/{baseline,full}_depth.json and
# prints the two models' abs rel (metric and median-scaled) and med(D*)/med(D). Reuses finished runs.
set -euo pipefail
if [ $# -lt 4 ]; then echo "usage: $0 DEMO_DIR OUT BASE FT [TRAIN_BAG ...]" >&2; exit 2; fi
demo=$1; out=$2; base=$3; ft=$4; shift 4
train=("$@"); [ ${#train[@]} -gt 0 ] || train=("$demo"/data/train_*)
tests=("$demo"/data/test_*)
py=${PYTHON:-.venv/bin/python}
cfg=${CONFIG:-config/train_synth_cpu.yaml}
objnet=${OBJNET:-$demo/objnet/checkpoints/last.pt}
mkdir -p "$out"
run() { OMP_NUM_THREADS=1 $py -m objdepth_ros.cli "$@" --threads 1 --no-progress; }
[ -e "$out/baseline/checkpoints/last.pt" ] || run train --config $cfg --data "${train[@]}" --out "$out/baseline" \
    --steps "$base" --mode baseline > "$out/baseline.log" 2>&1
[ -e "$out/full/checkpoints/last.pt" ] || run train --config $cfg --data "${train[@]}" --out "$out/full" \
    --steps "$ft" --mode full --objects-checkpoint "$objnet" \
    --init "$out/baseline/checkpoints/last.pt" > "$out/full.log" 2>&1
for model in baseline full; do
  preds=()
  for bag in "${tests[@]}"; do
    d=$(basename "$bag"); p="$out/pred/$model/$d"; preds+=("$p")
    extra=(); [ $model = baseline ] && extra=(--no-objects)
    [ -e "$p" ] || OMP_NUM_THREADS=1 $py -m objdepth_ros.cli infer --checkpoint "$out/$model/checkpoints/last.pt" \
        --bag "$bag" --out "$p" --params config/objdepth_node.yaml "${extra[@]}" > "$out/infer_${model}_$d.log" 2>&1
  done
  OMP_NUM_THREADS=1 $py -m objdepth_ros.cli eval depth --pred "${preds[@]}" --gt "${tests[@]}" \
      --json "$out/${model}_depth.json" > "$out/${model}_depth.txt" 2>&1
done
$py - "$out" <<'PY'
import json
import sys
from pathlib import Path

out = Path(sys.argv[1])
for model in ("baseline", "full"):
    r = json.loads((out / f"{model}_depth.json").read_text())
    print(f"{model:8s} abs rel metric {r['unscaled']['abs_rel']:.3f}, median-scaled {r['median_scaled']['abs_rel']:.3f}, "
          f"d<1.25 median-scaled {r['median_scaled']['a1']:.3f}, med(D*)/med(D) {r['median_ratio']['median']:.3f}, "
          f"moving median-scaled {r['moving']['median_scaled']['abs_rel']:.3f}, spread {r['spread']['pred_log_std']:.2f}"
          f" / {r['spread']['gt_log_std']:.2f}")
PY
