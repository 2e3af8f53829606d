#!/usr/bin/env bash
# Regenerates every number and figure of docs/reproduction.md (8-10 minutes on 2 shared cores).
# Usage: [PY=PYTHON] bash docs/reproduce.sh [SWARMPATH]   (defaults: .venv/bin/python, .venv/bin/swarmpath)
set -euo pipefail
cd "$(dirname "$0")/.."
SP=${1:-.venv/bin/swarmpath}
PY=${PY:-.venv/bin/python}
OUT=out/repro
FIG=docs/figures
ALPHAS=0,0.25,0.5,0.75,1,1.25,1.5,1.75,2,2.25,2.5,2.75,3,3.5,4,5,6,8
mkdir -p "$FIG"

for s in fig6_complex fig9_arena; do
  # the shipped robots (hand-placed in the narrow passages), then 20 random placements of as many
  "$SP" sweep alpha "$s" --values "$ALPHAS" --out "$OUT/alpha_$s"
  "$SP" sweep alpha "$s" --values "$ALPHAS" --seeds 20 --out "$OUT/alpha_seeds_$s"
  cp "$OUT/alpha_$s/alpha.png" "$FIG/alpha_$s.png"
  cp "$OUT/alpha_$s/alpha_paths.png" "$FIG/alpha_paths_$s.png"
  cp "$OUT/alpha_$s/alpha.csv" "$FIG/alpha_$s.csv"
  cp "$OUT/alpha_seeds_$s/alpha.png" "$FIG/alpha_seeds_$s.png"
  cp "$OUT/alpha_seeds_$s/alpha.csv" "$FIG/alpha_seeds_$s.csv"

  # Fig. 7 right: the scenario's alpha, then the paper's alpha = 0
  "$SP" sweep degree "$s" --degrees 3:20 --networks 10 --out "$OUT/degree_$s"
  "$SP" sweep degree "$s" --degrees 3:20 --networks 10 --alpha 0 --out "$OUT/degree_alpha0_$s"
  for d in degree degree_alpha0; do
    cp "$OUT/${d}_$s/degree.png" "$FIG/${d}_$s.png"
    cp "$OUT/${d}_$s/degree_summary.csv" "$FIG/${d}_$s.csv"
  done
done

# Fig. 7 left as the paper ran it: the Fig. 6 environment with 1000 robots (10 random placements)
"$SP" sweep alpha fig6_complex --values 0,0.5,1,1.5,2,2.5,3,4,6,8 --seeds 10 --robots 1000 --out "$OUT/alpha_1000_fig6_complex"
cp "$OUT/alpha_1000_fig6_complex/alpha.png" "$FIG/alpha_1000_fig6_complex.png"
cp "$OUT/alpha_1000_fig6_complex/alpha_paths.png" "$FIG/alpha_paths_1000_fig6_complex.png"
cp "$OUT/alpha_1000_fig6_complex/alpha.csv" "$FIG/alpha_1000_fig6_complex.csv"

# the same degrees reached by the range at the scenario's 339 robots (the speed target's case)
"$SP" sweep degree fig6_complex --degrees 3:20 --networks 10 --vary range --out "$OUT/degree_range_fig6_complex"
cp "$OUT/degree_range_fig6_complex/degree.png" "$FIG/degree_range_fig6_complex.png"
cp "$OUT/degree_range_fig6_complex/degree_summary.csv" "$FIG/degree_range_fig6_complex.csv"
# Table 1's rotation column: every alpha at tau 0, 0.5, 1 and 2
for s in fig6_complex fig9_arena; do
  "$SP" sweep alpha "$s" --values "$ALPHAS" --tau 0,0.5,1,2 --out "$OUT/alpha_tau_$s"
  cp "$OUT/alpha_tau_$s/alpha.png" "$FIG/alpha_tau_$s.png"
  cp "$OUT/alpha_tau_$s/alpha.csv" "$FIG/alpha_tau_$s.csv"
done

# Fig. 9 / Fig. 10: the band over the three 2.6 x 2.6 m environments
"$SP" sweep alpha fig9_arena fig9b_wall_openings fig9c_slotted_block --values "$ALPHAS" --out "$OUT/alpha_fig10"
cp "$OUT/alpha_fig10/alpha.png" "$FIG/alpha_fig10.png"
cp "$OUT/alpha_fig10/alpha_paths.png" "$FIG/alpha_paths_fig10.png"
cp "$OUT/alpha_fig10/alpha.csv" "$FIG/alpha_fig10.csv"
# the same band in the swept model (fewer alphas: a swept plan costs more)
"$SP" sweep alpha fig9_arena fig9b_wall_openings fig9c_slotted_block --values 0,1,1.5,2,3,4,8 --model swept --out "$OUT/alpha_fig10_swept"
cp "$OUT/alpha_fig10_swept/alpha.png" "$FIG/alpha_fig10_swept.png"
cp "$OUT/alpha_fig10_swept/alpha.csv" "$FIG/alpha_fig10_swept.csv"

# Fig. 8: the door world before and after the upper door closes, with the carried box
"$PY" -m deploy.experiments.before_after "$FIG/fig8_before_after.png"
for f in "$OUT"/*/sweep.json; do echo "$f $(grep -h wall_s "$f")"; done
