#!/usr/bin/env bash
# The node's scale correction, three ways, on one checkpoint and a set of test drives: the static objects'
# motion (perception.scale_source: motion), the boxes' depth (depth), and none (scale_correction false).
# Runs `objdepth infer` and `objdepth eval depth|odom` for each and prints the main figures.
#   bash experiments/scale_source.sh CHECKPOINT OUT BAG [BAG ...]
set -euo pipefail
ckpt=$1; out=$2; shift 2
bin=${OBJDEPTH:-.venv/bin/objdepth}
mkdir -p "$out"
for variant in motion depth off; do
  params="$out/params_$variant.yaml"
  case $variant in
    off) sed 's/scale_correction: true /scale_correction: false/' config/objdepth_node.yaml > "$params" ;;
    *) sed -E "s/scale_source: [a-z]+ /scale_source: $variant /" config/objdepth_node.yaml > "$params" ;;
  esac
  preds=()
  for bag in "$@"; do
    pred="$out/pred_$variant/$(basename "$bag")"
    [ -d "$pred" ] || "$bin" infer --checkpoint "$ckpt" --bag "$bag" --out "$pred" --params "$params" --device cpu
    preds+=("$pred")
  done
  "$bin" eval depth --pred "${preds[@]}" --gt "$@" --json "$out/depth_$variant.json" > /dev/null
  "$bin" eval odom --pred "${preds[@]}" --gt "$@" --json "$out/odom_$variant.json" > /dev/null
done
"${PYTHON:-.venv/bin/python}" - "$out" <<'PY'
import json, sys
out = sys.argv[1]
print("| scale correction | abs rel, metric | abs rel, median-scaled | med(D*)/med(D): median (std over frames) |"
      " moving abs rel, metric | scale (pred / true distance) | snippet ATE (m) |")
print("| --- | --- | --- | --- | --- | --- | --- |")
for v in ("motion", "depth", "off"):
    d = json.load(open(f"{out}/depth_{v}.json"))
    o = json.load(open(f"{out}/odom_{v}.json"))
    r = d["median_ratio"]
    print(f"| {v} | {d['unscaled']['abs_rel']:.3f} | {d['median_scaled']['abs_rel']:.3f} | {r['median']:.3f} "
          f"({r['std']:.3f}) | {d['moving']['unscaled']['abs_rel']:.3f} | {o['scale_ratio']:.3f} | "
          f"{o['snippet_ate']['mean']:.4f} |")
PY
