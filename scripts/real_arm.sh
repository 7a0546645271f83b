#!/usr/bin/env bash
# The real-arm path on the simulated Almega 16 with a realistic plant (scenario real_arm: model
# error, a payload the URDF lacks, sigmoid friction, torque and velocity noise, stamp jitter,
# drops): the commands a user runs on a real arm, and the figures of docs/REAL_ARM.md,
# "On a real arm". About 6 minutes on two cores.
# Usage: bash scripts/real_arm.sh [OUT_DIR]   (default out/real_arm)
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
OUT="${1:-out/real_arm}"
mkdir -p "$OUT"
# The observer of this path: the momentum FTO with alpha = 1 (see the README for why).
OBS=(--set fto_observer.observer=fto_momentum --set fto_observer.alpha=1.0)
OTHER_SEEDS=(--set almega_sim.noise.seed=21 --set almega_sim.effort_sensor.seed=22
             --set almega_sim.timing.seed=23)
step() { echo; echo "== $*"; }

step "0. the nominal model on the realistic plant (the former defaults: alpha 0.7, 8/12 N·m)"
python -m almega_fto_ros.cli.simulate --scenario real_arm --observers fto_momentum,gmo \
  --set fto_observer.alpha=0.7 --set fto_observer.collision.contact_threshold=8.0 \
  --set fto_observer.collision.collision_threshold=12.0 --json "$OUT/nominal.json" --overwrite

step "1. an excitation trajectory (the identification scenario packages this one)"
python -m almega_fto_ros.cli.excite --model almega16_3axis --out "$OUT/excite" --overwrite

step "2. record the contact-free identification run through the ROS system (lockstep, 60 s)"
python -m almega_fto_ros.cli.bringup --scenario identification --mode lockstep \
  --record "$OUT/ident.mcap" --overwrite --no-status
python -m almega_fto_ros.cli.simulate --scenario identification --duration 0.01 \
  --export-plant "$OUT/plant" --overwrite > /dev/null

step "3. identify the dynamic parameters and the friction (last 30 % held out)"
python -m almega_fto_ros.cli.identify "$OUT/ident.mcap" --model almega16_3axis \
  --out "$OUT/ident" --overwrite

step "4. replay the held-out 30 %: nominal, identified and TRUE plant model"
for obs in gmo fto_momentum:1.0 fto_momentum:0.7; do
  name="${obs%%:*}"; sets=(--set "fto_observer.observer=$name")
  [[ "$obs" == *:* ]] && sets+=(--set "fto_observer.alpha=${obs##*:}")
  tag="${obs/:/_a}"
  python -m almega_fto_ros.cli.replay "$OUT/ident.mcap" --no-progress --from 70% "${sets[@]}" \
    --json "$OUT/holdout_nominal_$tag.json" --overwrite > /dev/null
  python -m almega_fto_ros.cli.replay "$OUT/ident.mcap" --no-progress --from 70% "${sets[@]}" \
    --params-file "$OUT/ident/identified.yaml" --json "$OUT/holdout_identified_$tag.json" \
    --overwrite > /dev/null
  python -m almega_fto_ros.cli.replay "$OUT/ident.mcap" --no-progress --from 70% "${sets[@]}" \
    --params-file "$OUT/plant/plant.yaml" --json "$OUT/holdout_true_$tag.json" \
    --overwrite > /dev/null
done

step "5. calibrate the thresholds on another contact-free run (the real_arm motion, other seeds)"
python -m almega_fto_ros.cli.simulate --scenario real_arm --params-file "$OUT/ident/identified.yaml" \
  "${OBS[@]}" "${OTHER_SEEDS[@]}" --duration 59.5 --out "$OUT/free.mcap" --overwrite > /dev/null
python -m almega_fto_ros.cli.calibrate "$OUT/free.mcap" --no-progress \
  --params-file "$OUT/ident/identified.yaml" "${OBS[@]}" --out "$OUT/thresholds.yaml" --overwrite

step "6. identified model + calibrated thresholds: 60 s contact-free, then the 150 N push"
python -m almega_fto_ros.cli.simulate --scenario real_arm --params-file "$OUT/ident/identified.yaml" \
  --params-file "$OUT/thresholds.yaml" --json "$OUT/final.json" --overwrite

step "summary"
python - "$OUT" <<'EOF'
import json
import sys
from pathlib import Path

out = Path(sys.argv[1])


def load(name):
    return json.loads((out / name).read_text())


def fmt(values):
    return ' / '.join(f'{v:.3g}' for v in values)


nominal = load('nominal.json')
for obs in ('fto_momentum', 'gmo'):
    t = nominal[obs]['columns']
    print(f'nominal {obs}: phantom RMS {fmt(t["rms"]["values"])}, max {fmt(t["max"]["values"])} '
          'N·m over 60 s')
col = nominal['collision']['columns']
print(f"nominal, former default thresholds 8/12 N·m: false positives {col['false positives']['values'][0]:g}, "
      f"flagged {col['flagged outside events']['values'][0]:.1f} s of 60")
print('held-out residual RMS [N·m]     nominal | identified | true plant | id/true | nom/id')
for tag in ('gmo', 'fto_momentum_a1.0', 'fto_momentum_a0.7'):
    r = {k: load(f'holdout_{k}_{tag}.json')['residual']['rms']
         for k in ('nominal', 'identified', 'true')}
    ratio = max(i / t for i, t in zip(r['identified'], r['true']))
    gain = min(n / i for n, i in zip(r['nominal'], r['identified']))
    print(f"  {tag:<18} {fmt(r['nominal'])} | {fmt(r['identified'])} | {fmt(r['true'])} | "
          f"{ratio:.3f}x | {gain:.1f}x")
final = load('final.json')['collision']['columns']
delay = [v['values'][0] for k, v in final.items() if k.startswith('delay')]
print(f"identified + calibrated: false positives {final['false positives']['values'][0]:g} in "
      f"60 s, 150 N push detected after {delay[0]:g} ms")
EOF
