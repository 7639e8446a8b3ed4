#!/usr/bin/env bash
# Regenerates the verification reports these pages show (run from the repository root, with
# homtrack installed: `make install`). Each command writes report.md, report.json, metrics.npz,
# figures and replay files into its folder. The states are drawn per shard (homtrack.study.shards),
# so the reports are the same whether a study runs in-process, with --devices or with --dask.
set -euo pipefail
H=${HOMTRACK:-.venv/bin/homtrack}
$H verify --system sphere --n 100000 --speeds 1,10 --out docs/verification/sphere
$H verify --system so3 --n 10000 --speeds 1,10 --t-final 12 --out docs/verification/so3
$H verify --system aerial --n 10000 --speeds 1,5 --t-final 12 --out docs/verification/aerial
$H verify --system satellite --n 4096 --speeds 1,5 --t-final 20 --out docs/verification/satellite
$H verify --system satellite_spin --n 4096 --speeds 1,5 --t-final 20 --out docs/verification/satellite_spin
$H verify --system quadrotor --n 10000 --speeds 1,10 --dt 5e-3 --controllers homtrack,lee,homtrack_lee_yaw --out docs/verification/quadrotor
$H verify --system general:stiefel --n 256 --speeds 1 --t-final 16 --dt 0.02 --out docs/verification/general_stiefel
$H verify --system general:double_pendulum --n 256 --speeds 1 --t-final 16 --dt 0.02 --out docs/verification/general_double_pendulum
