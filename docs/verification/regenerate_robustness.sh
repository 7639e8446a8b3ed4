#!/usr/bin/env bash
# Regenerates the robustness page's sweeps (run from the repository root after `make install`):
# each prints its table; the studies go to out/robustness/, the figures the page shows are copied
# into docs/verification/robustness/. A perturbed loop's exit status is 1 when the paper's
# controller does not settle everywhere (the saturation sweep's lowest levels, by design), so
# failures do not stop the script.
H=${HOMTRACK:-.venv/bin/homtrack}
O=out/robustness
D=docs/verification/robustness
mkdir -p $D
$H verify --system so3 --n 1024 --speeds 1 --t-final 10 --control-rate 100,200,500,1000 --out $O/rate
$H verify --system so3 --n 1024 --speeds 1 --t-final 15 --disturbance 0.01 --out $O/disturbance
$H verify --system aerial --n 1024 --speeds 1 --t-final 15 --saturation 12,15,20,40 --out $O/saturation
$H verify --system so3 --n 1024 --speeds 1 --t-final 10 --control-rate 100 --delay 0.01,0.02,0.05,0.1 --out $O/delay
$H verify --system so3 --n 1024 --speeds 1 --t-final 10 --mismatch 0.05,0.1,0.2,0.4 --out $O/mismatch
$H verify --system so3 --n 1024 --speeds 1 --t-final 10 --control-rate 100 --noise 0.001,0.003,0.01,0.03 --out $O/noise
cp $O/rate/sweep_so3_control_rate.png $O/saturation/sweep_aerial_saturation.png $O/delay/sweep_so3_delay.png \
   $O/mismatch/sweep_so3_mismatch.png $O/noise/sweep_so3_noise.png $D/
